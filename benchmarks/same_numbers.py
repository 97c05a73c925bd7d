"""The numbers a refactor must not change, written to an .npz, and two such files compared bit for bit.

    python benchmarks/same_numbers.py write AFTER.npz
    git worktree add /tmp/base REV && (cd /tmp/base && pip install -e . -q && \
        python /path/to/benchmarks/same_numbers.py write /tmp/BEFORE.npz)
    python benchmarks/same_numbers.py compare /tmp/BEFORE.npz AFTER.npz

It records, in float32: the depth-plane trajectory (the deployment scenario with noise, every signal;
a fractional delay too), the 6-DOF trajectory of a ramped depth change, the closed-loop matrix of the
nominal loop, and the running costs of a 64-vehicle depth-plane fleet and an 8-vehicle 6-DOF fleet on
both engines (the native kernel and the lax.scan). The names it needs are looked up where the current
layout keeps them and where the earlier flat one did, so one script serves both sides.
"""

from __future__ import annotations

import argparse
import importlib
import sys

import numpy as np


def _find(name: str, *modules: str):
    """`name` from the first of `modules` that has it."""
    for module in modules:
        try:
            return getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError):
            continue
    raise ImportError(f"{name} is in none of {modules}")


def numbers() -> dict[str, np.ndarray]:
    import jax

    from remus_jax import DEPLOYMENT, PAPER_UNCERTAINTY, REMUS_NOMINAL, fly, h2_cascade, pd_cascade, sample_vehicles
    from remus_jax import simulate
    from remus_jax.fleet import fleet_costs, fleet_delay_line

    cost_fold = _find("cost_fold", "remus_jax.costs")
    flat = "remus_jax."  # the earlier layout's modules
    closed_loop_matrix = _find("closed_loop_matrix", "remus_jax.analysis.closed_loop", flat + "closed_loop")
    depth_plane_model = _find("depth_plane_model", "remus_jax.plants.linear", flat + "closed_loop")
    vehicle_delay_line = _find("vehicle_delay_line", "remus_jax.simulate")
    six_jit = _find("rollout_jit", flat + "nonlinear", "remus_jax.simulate")

    out = {}
    scenario = DEPLOYMENT.replace(horizon=120.0, pitch_disturbance_time=40.0, depth_disturbance_time=80.0,
                                  noise_depth=0.02, noise_pitch=0.002)
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, scenario.dt)
    for field, values in simulate(REMUS_NOMINAL, cascade, scenario)._asdict().items():
        out[f"linear_{field}"] = np.asarray(values)
    out["fractional_delay_z"] = np.asarray(simulate(REMUS_NOMINAL.replace(tau=0.42), cascade, scenario).z)
    ramp = scenario.replace(reference_rate=0.05)
    rate_pd = pd_cascade(ramp.dt, 0.21, 2.0, -1.3, derivative="rate")
    flight = six_jit(fly(REMUS_NOMINAL), rate_pd, ramp, vehicle_delay_line(REMUS_NOMINAL, ramp))
    for field, values in flight._asdict().items():
        out[f"sixdof_{field}"] = np.asarray(values)
    out["closed_loop"] = np.asarray(closed_loop_matrix(depth_plane_model(REMUS_NOMINAL), cascade, 0.05, 8))
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), 64)
    flying = fly(jax.tree_util.tree_map(lambda leaf: leaf[:8], vehicles))
    for engine in ("scan", "native"):
        costs = fleet_costs(vehicles, cascade, scenario, fleet_delay_line(vehicles, scenario), cost_fold(scenario),
                            engine=engine)
        for index, values in enumerate(costs):
            out[f"fleet_{engine}_{index}"] = np.asarray(values)
        costs = fleet_costs(flying, rate_pd, ramp, fleet_delay_line(flying, ramp), cost_fold(ramp), engine=engine)
        for index, values in enumerate(costs):
            out[f"sixdof_fleet_{engine}_{index}"] = np.asarray(values)
    return out


def compare(before: str, after: str) -> int:
    a, b = np.load(before), np.load(after)
    missing = sorted(set(a.files) ^ set(b.files))
    differ = [name for name in sorted(set(a.files) & set(b.files))
              if not np.array_equal(a[name], b[name], equal_nan=True)]
    for name in differ:
        print(f"{name}: differs by up to {np.max(np.abs(a[name] - b[name])):.3g}")
    for name in missing:
        print(f"{name}: in one file only")
    print(f"{len(a.files)} arrays; {len(differ)} differ, {len(missing)} in one file only")
    return 1 if differ or missing else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("write").add_argument("out")
    compared = commands.add_parser("compare")
    compared.add_argument("before")
    compared.add_argument("after")
    args = parser.parse_args()
    if args.command == "compare":
        return compare(args.before, args.after)
    np.savez(args.out, **numbers())
    return 0


if __name__ == "__main__":
    sys.exit(main())
