"""The `remus-jax` commands, one module each: `add(commands)` adds its flags, `run(args)` runs it."""
