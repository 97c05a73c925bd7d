"""Analysis of a cascade around linear models: pure functions, no simulation.

- `closed_loop`: the loop as one matrix, its spectral radius and decay rate;
- `margins`: classical margins at the fin input (gain, phase, delay, Ms) and noise to fin;
- `robust`: the paper's robust-stability tests |T| < 1/|Delta_m| (Fig. 6);
- `metrics`: step-response figures of a trajectory.
"""
