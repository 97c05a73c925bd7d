"""Batch evaluation: `vmap` of the single-vehicle rollout, in chunks, sharded over devices and processes.

`fleet_costs` is the pure, jitted, differentiable batch (what the tuner calls), on the
native kernel where it applies (`remus_jax.native`) and on `jax.vmap` of the `lax.scan`
rollout otherwise (`ENGINES`);
`evaluate_fleet` runs any number of vehicles in fixed-size chunks so that memory
stays bounded, spreads each chunk over this process's devices, and reports progress
through a callback (the core never draws a progress bar itself).

With several processes (`jax.distributed`), every process holds the same fleet,
`evaluate_fleet` simulates only its block (`process_block`) and gathers every
block's results, so each process ends with the single-process answer; `spread_fleet`
lays a fleet over every process's devices for a jitted objective whose reductions
XLA then makes across processes.
"""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from remus_jax import native
from remus_jax.controllers import Cascade
from remus_jax.costs import CostFold, RunningCosts, cost_fold, is_stable
from remus_jax.delay import DelayLine, delay_line, is_whole
from remus_jax.plant import Vehicle
from remus_jax.scenario import Scenario
from remus_jax.simulate import rollout
from remus_jax.uncertainty import batch_size, take
from remus_jax.validation import RemusValueError


ENGINES = ("auto", "native", "scan")
"""How a fleet is simulated: the native kernel where it applies ("auto"), the kernel or an error
("native"), or `jax.vmap` of the `lax.scan` rollout ("scan", the reference; reverse mode needs it)."""


def check_engine(engine: str) -> str:
    """`engine`, or a `RemusValueError` naming it and `ENGINES`."""
    if engine not in ENGINES:
        raise RemusValueError(f"engine = {engine!r} is unknown; choose one of {', '.join(ENGINES)}")
    return engine


def scan_reason(vehicles, cascade: Cascade, scenario: Scenario, delay: DelayLine, fold: CostFold,
                engine: str = "auto") -> str | None:
    """None where `engine` runs this fleet on the native kernel, else why the `lax.scan` path runs it."""
    if check_engine(engine) == "scan":
        return "engine = 'scan'"
    return native.why_not(vehicles, cascade, scenario, delay, fold)


def _fleet(vehicles, cascade: Cascade, scenario: Scenario, delay: DelayLine, fold: CostFold,
           engine: str = "auto") -> RunningCosts:
    reason = scan_reason(vehicles, cascade, scenario, delay, fold, engine)
    if reason is None:
        return native.fleet_costs(vehicles, cascade, scenario, delay, fold)
    if engine == "native":
        raise RemusValueError(f"engine = 'native' cannot run this fleet: {reason}")
    return native.reference_costs(vehicles, cascade, scenario, delay, fold)


fleet_costs = jax.jit(_fleet, static_argnames=("scenario", "delay", "fold", "engine"))
"""RunningCosts of every vehicle in a batch, one shared cascade: (vehicles, cascade, scenario, delay, fold,
engine="auto"); see `ENGINES`. Forward mode works on every engine, reverse mode on "scan"."""


def engine_of(vehicles, cascade: Cascade, scenario: Scenario, engine: str = "auto") -> str:
    """What `evaluate_fleet` runs this fleet on: "native", or "scan" with the reason the kernel does not."""
    reason = scan_reason(vehicles, cascade, scenario, fleet_delay_line(vehicles, scenario), cost_fold(scenario),
                         engine)
    return "native" if reason is None else f"scan ({reason})"


def _grid(vehicles: Vehicle, cascades: Cascade, scenario: Scenario, delay: DelayLine, fold: CostFold) -> RunningCosts:
    return jax.vmap(lambda cascade: _fleet(vehicles, cascade, scenario, delay, fold))(cascades)


grid_costs = jax.jit(_grid, static_argnames=("scenario", "delay", "fold"))
"""RunningCosts for a batch of cascades (leading axis) times a batch of vehicles."""


def fleet_delay_line(vehicles: Vehicle, scenario: Scenario) -> DelayLine:
    """The delay line covering every vehicle's tau."""
    taus = np.asarray(vehicles.tau, dtype=float)
    whole = bool(np.all([is_whole(tau, scenario.dt) for tau in np.unique(taus)]))
    return delay_line(float(taus.min()), float(taus.max()), scenario.dt, exact=scenario.exact_delay, whole=whole)


def _shard(tree, devices: int):
    """`tree` spread along its batch axis over this process's `devices` (one: left where it is)."""
    if devices == 1:
        return tree
    mesh = Mesh(np.array(jax.local_devices()), ("vehicles",))
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec("vehicles")))


def shard_fleet(vehicles: Vehicle) -> Vehicle:
    """`vehicles` spread over this process's devices along the batch axis, so a jitted fleet function
    runs on all of them.

    A batch that does not divide evenly among the devices stays where it is.
    """
    devices = jax.local_device_count()
    return _shard(vehicles, devices) if batch_size(vehicles) % devices == 0 else vehicles


def spread_fleet(vehicles: Vehicle) -> Vehicle:
    """`vehicles` (the same on every process) laid over every device of every process, each process
    holding its `process_block`: the argument of a jitted fleet objective, whose reductions XLA then
    makes across processes. With one process, `shard_fleet`.

    Raises unless the fleet divides evenly among all the devices (uneven blocks would change the
    objective's statistics).
    """
    if jax.process_count() == 1:
        return shard_fleet(vehicles)
    total = batch_size(vehicles)
    check_spread(total)
    sharding = NamedSharding(Mesh(np.array(jax.devices()), ("vehicles",)), PartitionSpec("vehicles"))
    start, stop = process_block(total)
    return jax.tree_util.tree_map(
        lambda leaf: jax.make_array_from_process_local_data(sharding, np.asarray(leaf)[start:stop],
                                                            np.shape(leaf)), vehicles)


def lay_out(vehicles, cascade: Cascade, scenario: Scenario, engine: str = "auto"):
    """`vehicles` where a jitted fleet function of `cascade` on `engine` should take them: on one device where
    the native kernel runs them (it spreads them over every core itself, `remus_jax.native.THREADS`),
    otherwise laid over every device (`spread_fleet`) for the `lax.scan` path."""
    reason = scan_reason(vehicles, cascade, scenario, fleet_delay_line(vehicles, scenario), cost_fold(scenario),
                         engine)
    return vehicles if reason is None else spread_fleet(vehicles)


def check_spread(total: int) -> None:
    """Raise unless a fleet of `total` can be laid evenly over every process's devices (`spread_fleet`)."""
    devices = jax.device_count()
    if jax.process_count() > 1 and total % devices:
        below, above = total // devices * devices, -(-total // devices) * devices
        raise RemusValueError(f"{total} training vehicles cannot be split evenly over the {devices} devices of "
                              f"{jax.process_count()} processes; use a multiple of {devices}, e.g. "
                              f"{below or above} or {above}")


def process_block(total: int) -> tuple[int, int]:
    """This process's vehicles [start, stop) of a fleet of `total`: contiguous, in process order,
    ceil(total / processes) each (the last ones may hold fewer, or none)."""
    size = block_size(total)
    index = jax.process_index()
    return min(total, index * size), min(total, (index + 1) * size)


def block_size(total: int) -> int:
    """Vehicles each process's block holds, or is padded to: ceil(total / processes)."""
    return -(-total // jax.process_count())


def gather_blocks(block: dict[str, np.ndarray], total: int) -> dict[str, np.ndarray]:
    """Every process's `block` of per-vehicle arrays (each padded to ceil(total / processes)), joined in
    process order and cut to `total`: the same arrays on every process."""
    if jax.process_count() == 1:
        return {name: value[:total] for name, value in block.items()}
    # gloo carries numbers: booleans travel as bytes.
    kinds = {name: value.dtype for name, value in block.items()}
    sent = {name: value.astype(np.uint8) if value.dtype == bool else value for name, value in block.items()}
    gathered = multihost_utils.process_allgather(sent, tiled=True)
    return {name: np.asarray(value).astype(kinds[name])[:total] for name, value in gathered.items()}


def evaluate_fleet(
    vehicles: Vehicle,
    cascade: Cascade,
    scenario: Scenario,
    *,
    chunk_size: int = 10_000,
    fold: CostFold | None = None,
    on_chunk: Callable[[int, int], None] | None = None,
    engine: str = "auto",
) -> dict[str, np.ndarray]:
    """RunningCosts and stability of every vehicle, as numpy arrays of shape (n,).

    With several processes each simulates its `process_block` and every process returns
    the whole fleet's arrays (`gather_blocks`).

    Args:
        vehicles: batched `Vehicle` (see `remus_jax.uncertainty`), the same on every process.
        cascade: one cascade shared by all vehicles (designed on the nominal model).
        scenario: run settings.
        chunk_size: vehicles per compiled call; the last chunk is padded, so one
            compilation serves the whole fleet. Rounded up to a multiple of the
            process's device count.
        fold: cost settings; `cost_fold(scenario)` by default.
        on_chunk: called as on_chunk(vehicles_done, total) of this process's block after each chunk.
        engine: how the chunks are simulated (`ENGINES`).

    Returns:
        One array per `RunningCosts` field, plus "stable" (bool).
    """
    total = batch_size(vehicles)
    if total <= 0:
        raise RemusValueError(f"the fleet holds {total} vehicles; at least 1 is required")
    if chunk_size <= 0:
        raise RemusValueError(f"chunk_size = {chunk_size} is not allowed; it must be > 0")
    vehicles.validate()
    fold = fold or cost_fold(scenario)
    delay = fleet_delay_line(vehicles, scenario)
    devices = jax.local_device_count()
    first, last = process_block(total)
    # Every process runs a block of the same size: an empty or short one repeats the fleet's last vehicle.
    block = block_size(total)
    size = int(math.ceil(min(chunk_size, block) / devices) * devices)
    host = jax.tree_util.tree_map(np.asarray, vehicles)
    # The kernel spreads a chunk over the cores itself; the scan is laid over the devices.
    spread = devices if scan_reason(vehicles, cascade, scenario, delay, fold, engine) is not None else 1
    pieces = []
    for start in range(first, first + block, size):
        stop = min(start + size, first + block)
        index = np.minimum(np.arange(start, start + size), total - 1)
        chunk = _shard(take(host, index), spread)
        costs = fleet_costs(chunk, cascade, scenario, delay, fold, engine)
        costs = jax.tree_util.tree_map(lambda leaf: np.asarray(leaf)[: stop - start], costs)
        pieces.append(costs._asdict() | {"stable": np.asarray(is_stable(RunningCosts(**costs._asdict())))})
        if on_chunk is not None:
            on_chunk(min(stop, last) - first, last - first)
    local = {name: np.concatenate([piece[name] for piece in pieces]) for name in pieces[0]}
    return gather_blocks(local, total)


CVAR_ALPHA = 0.10
"""CVaR level of the summaries: the mean over the worst 10% of stable vehicles."""


def cvar(values: np.ndarray, alpha: float = CVAR_ALPHA) -> float:
    """Mean of the largest ceil(alpha n) values."""
    ordered = np.sort(np.asarray(values, dtype=float))[::-1]
    return float(ordered[: max(1, int(math.ceil(alpha * ordered.size)))].mean())


def fleet_summary(costs: dict[str, np.ndarray], vehicles: Vehicle, fin_limit: float) -> dict:
    """Statistics of a fleet's ISE and fin use over its stable vehicles.

    Unstable vehicles are counted and listed separately; they never enter the
    statistics, which stay finite even if every vehicle diverged (then they are None).
    """
    stable = np.asarray(costs["stable"], dtype=bool)
    n = int(stable.size)
    ise = np.asarray(costs["ise"], dtype=float)
    peak_fin = np.asarray(costs["peak_fin"], dtype=float)
    params = lambda i: {name: float(np.asarray(getattr(vehicles, name))[i]) for name in Vehicle.__dataclass_fields__}  # noqa: E731
    unstable_index = np.flatnonzero(~stable)
    summary: dict = {"n": n, "stable_fraction": float(stable.mean()), "n_unstable": int(unstable_index.size)}
    if stable.any():
        good = ise[stable]
        worst = int(np.flatnonzero(stable)[np.argmax(good)])
        summary |= {
            "ise_mean": float(good.mean()),
            "ise_median": float(np.median(good)),
            "ise_p95": float(np.percentile(good, 95)),
            "ise_p99": float(np.percentile(good, 99)),
            "ise_max": float(good.max()),
            "ise_cvar10": cvar(good),
            "peak_fin_max_rad": float(peak_fin[stable].max()),
            "fin_limit_exceed_fraction": float(np.mean(peak_fin[stable] > fin_limit)),
            "peak_applied_fin_max_rad": float(np.asarray(costs["peak_applied_fin"])[stable].max()),
            "saturated_time_mean_s": float(np.asarray(costs["saturated_time"])[stable].mean()),
            "saturated_time_max_s": float(np.asarray(costs["saturated_time"])[stable].max()),
            "fin_activity_mean": float(np.asarray(costs["fin_activity"])[stable].mean()),
            "worst_vehicle": {"index": worst, "ise": float(ise[worst]), **params(worst)},
        }
    else:
        summary |= {key: None for key in ("ise_mean", "ise_median", "ise_p95", "ise_p99", "ise_max", "ise_cvar10",
                                          "peak_fin_max_rad", "fin_limit_exceed_fraction", "peak_applied_fin_max_rad",
                                          "saturated_time_mean_s", "saturated_time_max_s", "fin_activity_mean",
                                          "worst_vehicle")}
    summary["unstable"] = {
        "count": int(unstable_index.size),
        "first_indices": [int(i) for i in unstable_index[:20]],
        "vehicles": [params(int(i)) for i in unstable_index[:5]],
    }
    return summary


ENVELOPE_FIELDS = ("z", "theta", "delta_s_cmd")


def _decimated(vehicles, cascade: Cascade, scenario: Scenario, delay: DelayLine, stride: int):
    def one(vehicle):
        trajectory = rollout(vehicle, cascade, scenario, delay)
        return {name: getattr(trajectory, name)[::stride] for name in ENVELOPE_FIELDS}

    return jax.vmap(one)(vehicles)


decimated_trajectories = jax.jit(_decimated, static_argnames=("scenario", "delay", "stride"))
"""z, theta and delta_s_cmd of a batch, every `stride`-th step, each (vehicles, steps)."""


def fleet_envelope(
    vehicles: Vehicle,
    cascade: Cascade,
    scenario: Scenario,
    *,
    percentiles: tuple[float, ...] = (5.0, 50.0, 95.0),
    points: int = 2000,
    chunk_size: int = 64,
) -> dict[str, np.ndarray]:
    """Per-time percentiles of z, theta and delta_s_cmd over `vehicles` (Fig. 5 bands).

    Trajectories are kept every `stride` steps (about `points` samples per run) so
    that memory stays small; pass a subsample of a large fleet.

    Returns:
        "t" (samples,); per field, an array (len(percentiles), samples); and "runs",
        per field the decimated trajectory of every vehicle, (n, samples).
    """
    total = batch_size(vehicles)
    stride = max(1, scenario.num_steps // points)
    delay = fleet_delay_line(vehicles, scenario)
    pieces = []
    for start in range(0, total, chunk_size):
        index = np.minimum(np.arange(start, start + chunk_size), total - 1)
        chunk = decimated_trajectories(take(vehicles, jnp.asarray(index)), cascade, scenario, delay, stride)
        pieces.append({name: np.asarray(value)[: min(chunk_size, total - start)] for name, value in chunk.items()})
    runs = {name: np.concatenate([piece[name] for piece in pieces]) for name in ENVELOPE_FIELDS}
    envelope = {name: np.percentile(values, percentiles, axis=0) for name, values in runs.items()}
    envelope["t"] = np.arange(0, scenario.num_steps, stride) * scenario.dt
    envelope["runs"] = runs
    return envelope
