"""The tune's pipeline (`remus-jax tune`), one concept per module: its configuration (`config`), its fleets (`fleet`),
the search and its start (`search`), checkpoints and resume (`checkpoints`), the stage timings (`stages`), the
figures (`figures`), the decision report (`decision`), the goals' front (`front`), and the run that joins them
(`pipeline`)."""
