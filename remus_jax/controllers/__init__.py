"""The controllers: the cascade of Fig. 2 and the families built on it.

- `cascade`: `LinearController`, `Cascade` and its anti-windup, Tustin sampling;
- `h2`: the paper's H2 cascade, eqs. (37) and (49);
- `pd`: Prestero's PD/P baseline, and the same fin law by its loop gains;
- `heave`: the heave-aware H2 cascade (a pitch-rate SAS, the paper's design on the augmented model);
- `families`: the registry of controller families (`FAMILIES`), their knobs and how a tune searches them.
"""
