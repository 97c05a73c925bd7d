"""Benchmark: how close the fleet loops come to this machine's floating-point limit.

Run:  python benchmarks/roofline.py [--samples 10000] [--out benchmarks/results/roofline.json]

Three numbers per loop (the linear H2 fleet of `benchmarks/fleet_throughput.py` and the
6-DOF fleet of `benchmarks/nonlinear_throughput.py`, each on the `lax.scan` path and on
its native kernel), float32, one host device per core:

- operations per vehicle-step, counted in the program itself (one vehicle's rollout
  with its costs, as a jaxpr, before XLA fuses it; each arithmetic primitive one
  operation per element) at two horizons, the difference over the extra steps, so
  set-up work does not enter (XLA's `cost_analysis` counts a loop body once);
- vehicle-steps/s, best of three after compile;
- the machine's achievable float32 rate under XLA: a fused multiply-add loop over
  arrays that stay in cache, on every device at once (2 flops per element and pass);
  and its native rate: `fma_probe.cc`, independent FMA chains in SIMD registers,
  compiled with the kernel's flags, one copy per core at once. The scan loops are
  measured against the first, the native kernels against the second.

The fraction of the limit is operations per vehicle-step x vehicle-steps/s over that
rate. Comparisons and selects count as operations, which overstates the floating-point
work; a sine or cosine counts as one, which understates it (its polynomial is some twenty
operations, 24 of them per 6-DOF step).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

from remus_jax import native  # noqa: E402
from remus_jax.controllers.h2 import h2_cascade  # noqa: E402
from remus_jax.costs import cost_fold  # noqa: E402
from remus_jax.fleet import engine_of, evaluate_fleet, fleet_delay_line  # noqa: E402
from remus_jax.sharding import shard_fleet  # noqa: E402
from remus_jax.simulate import rollout  # noqa: E402
from remus_jax.plants.flying import fly  # noqa: E402
from remus_jax.plants.depth_plane import REMUS_NOMINAL  # noqa: E402
from remus_jax.scenario import REMUS_FIN_LIMIT, Scenario  # noqa: E402
from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles, take  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "roofline.json"
FMA_PASSES = 2000
FMA_WIDTH = 4096
"""Elements per device of the rate probe: 16 kB of float32, well inside a core's L1/L2 cache."""


def achievable_rate() -> float:
    """Float32 flops/s of a cache-resident fused multiply-add loop on every device at once."""
    devices = jax.device_count()
    sharding = NamedSharding(Mesh(np.array(jax.devices()), ("d",)), PartitionSpec("d"))
    x = jax.device_put(jnp.ones((devices, FMA_WIDTH), jnp.float32), sharding)

    @jax.jit
    def probe(x):
        # Eight independent chains per pass, so the FMA units are not waiting on one another.
        chains = [x + i for i in range(8)]

        def body(_, chains):
            return [c * 0.999999 + 1e-7 for c in chains]

        return sum(jax.lax.fori_loop(0, FMA_PASSES, body, chains))

    jax.block_until_ready(probe(x))
    best = min(_timed(lambda: jax.block_until_ready(probe(x))) for _ in range(5))
    return 2.0 * 8 * FMA_PASSES * devices * FMA_WIDTH / best


def native_rate() -> float | None:
    """Float32 flops/s of `fma_probe.cc` on every core at once, or None without a C++ compiler."""
    with tempfile.TemporaryDirectory() as folder:
        binary = Path(folder) / "fma_probe"
        try:
            subprocess.run(["c++", "-O3", "-march=native", "-std=c++17", str(Path(__file__).with_name("fma_probe.cc")),
                            "-o", str(binary)], check=True)
        except (OSError, subprocess.CalledProcessError):
            return None
        runs = [subprocess.Popen([str(binary), "200000000"], stdout=subprocess.PIPE, text=True)
                for _ in range(os.cpu_count() or 1)]
        return sum(float(run.communicate()[0].split()[0]) for run in runs)


def _timed(call) -> float:
    started = time.perf_counter()
    call()
    return time.perf_counter() - started


ARITHMETIC = {"add", "sub", "mul", "div", "neg", "max", "min", "abs", "sign", "select_n", "integer_pow", "sqrt",
              "rsqrt", "square", "exp", "log", "sin", "cos", "tan", "tanh", "logistic", "pow", "expm1", "log1p",
              "atan2", "erf", "clamp", "rem", "floor", "ceil", "round", "dot_general", "reduce_sum", "reduce_max",
              "reduce_min", "cumsum", "lt", "le", "gt", "ge", "eq", "ne", "and", "or", "not"}
"""Primitives counted as one operation per output element (a dot_general as 2 x its contraction)."""


def _operations(jaxpr) -> float:
    """Floating-point operations of one pass through `jaxpr` (nested jaxprs included, a scan's body
    times its length)."""
    total = 0.0
    for equation in jaxpr.eqns:
        inner = [value for value in equation.params.values() if hasattr(value, "jaxpr") or hasattr(value, "eqns")]
        if equation.primitive.name == "scan":
            total += equation.params["length"] * _operations(equation.params["jaxpr"].jaxpr)
            continue
        if inner:
            total += sum(_operations(getattr(value, "jaxpr", value)) for value in inner)
            continue
        name = equation.primitive.name
        if name in ARITHMETIC:
            size = sum(float(np.prod(var.aval.shape)) for var in equation.outvars)
            if name == "dot_general":
                (contract, _), _ = equation.params["dimension_numbers"]
                size *= 2 * float(np.prod([equation.invars[0].aval.shape[d] for d in contract]))
            total += size
    return total


def operations_per_step(program, horizons=(50.0, 100.0)) -> float:
    """Operations per step of `program(horizon)` -> (steps, closed jaxpr), taken as the difference between
    two horizons so that the set-up (sampling the plant, the delay line) does not enter. XLA's
    `cost_analysis` counts a loop's body once, whatever its trip count, so it cannot give this."""
    (steps_a, jaxpr_a), (steps_b, jaxpr_b) = (program(horizon) for horizon in horizons)
    return (_operations(jaxpr_b.jaxpr) - _operations(jaxpr_a.jaxpr)) / (steps_b - steps_a)


def flops_per_vehicle_step(vehicles, cascade, scenario_of, horizons=(50.0, 100.0)) -> float:
    """Operations per vehicle and step of one vehicle's rollout with its costs folded in: the
    program's own count (its jaxpr, before XLA fuses it; `operations_per_step`)."""
    one = take(vehicles, 0)

    def program(horizon):
        scenario = scenario_of(horizon)
        delay = fleet_delay_line(vehicles, scenario)
        return scenario.num_steps, jax.make_jaxpr(
            lambda v: rollout(v, cascade, scenario, delay, cost_fold(scenario)))(one)

    return operations_per_step(program, horizons)


def loop(name: str, vehicles, cascade, scenario_of, rate: float, engine: str = "auto") -> dict:
    """Operations per vehicle-step (of the scan's program: the kernel runs the same recursion), the
    rate on `engine` ("scan": the `lax.scan` path), and the fraction of `rate`."""
    vehicles = shard_fleet(vehicles)
    flops = flops_per_vehicle_step(vehicles, cascade, scenario_of)
    scenario = scenario_of(260.0)
    samples = int(np.shape(vehicles.tau)[0])
    evaluate_fleet(vehicles, cascade, scenario, chunk_size=samples, engine=engine)
    best = min(_timed(lambda: evaluate_fleet(vehicles, cascade, scenario, chunk_size=samples, engine=engine))
               for _ in range(3))
    steps_per_s = samples * scenario.num_steps / best
    achieved = flops * steps_per_s
    print(f"{name}: {flops:.0f} flops per vehicle-step, {steps_per_s:.3g} vehicle-steps/s, {achieved:.3g} flop/s, "
          f"{100 * achieved / rate:.1f}% of the {rate:.3g} flop/s limit", flush=True)
    return {"flops_per_vehicle_step": flops, "vehicle_steps_per_s": steps_per_s, "achieved_flops_per_s": achieved,
            "fraction_of_limit": achieved / rate, "samples": samples, "steps": scenario.num_steps,
            "engine": engine_of(vehicles, cascade, scenario, engine).split(" ")[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    rate = achievable_rate()
    print(f"achievable float32 rate under XLA: {rate:.3g} flop/s on {jax.device_count()} devices", flush=True)
    peak = native_rate()
    print(f"native float32 FMA rate: {peak:.3g} flop/s on {os.cpu_count()} cores" if peak else
          "no C++ compiler: no native rate", flush=True)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), args.samples)
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.05)

    def linear(horizon):
        return Scenario(dt=0.05, horizon=horizon, pitch_disturbance_time=horizon * 5 / 13,
                        depth_disturbance_time=horizon * 9 / 13)

    flying = fly(vehicles)

    def sixdof(horizon):
        return Scenario(dt=0.05, horizon=horizon, pitch_disturbance_time=horizon * 5 / 13,
                        depth_disturbance_time=horizon * 9 / 13, fin_limit=REMUS_FIN_LIMIT)

    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores", "jax": jax.__version__,
        "devices": jax.device_count(), "achievable_flops_per_s": rate, "native_flops_per_s": peak,
        "linear_h2": loop("linear H2 fleet, lax.scan", vehicles, cascade, linear, rate, "scan"),
        "linear_h2_native": (loop("linear H2 fleet, native kernel", vehicles, cascade, linear, peak, "auto")
                             if peak and native.LOADED else None),
        "sixdof_h2": loop("6-DOF H2 fleet, lax.scan", flying, cascade, sixdof, rate, "scan"),
        "sixdof_h2_native": (loop("6-DOF H2 fleet, native kernel", flying, cascade, sixdof, peak, "auto")
                             if peak and native.LOADED else None),
    }
    args.out.parent.mkdir(exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
