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

from remus_jax import native
from remus_jax.chunks import padded_piece
from remus_jax.controllers.cascade import Cascade, require_cascade
from remus_jax.costs import CostFold, RunningCosts, cost_fold, is_stable
from remus_jax.delay import DelayLine, delay_line, is_whole
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.scenario import Scenario, require_scenario
from remus_jax.simulate import rollout
from remus_jax.uncertainty import batch_size, take
from remus_jax.validation import RemusValueError, require_vehicle
from remus_jax.sharding import shard, block_size, gather_blocks, process_block, spread_fleet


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


def scan_costs(vehicles, cascade: Cascade, scenario: Scenario, delay: DelayLine, fold: CostFold) -> RunningCosts:
    """The "scan" engine, the reference: `jax.vmap` of the `lax.scan` rollout of the vehicles' plant."""
    return jax.vmap(lambda vehicle: rollout(vehicle, cascade, scenario, delay, fold))(vehicles)


def _fleet(vehicles, cascade: Cascade, scenario: Scenario, delay: DelayLine, fold: CostFold,
           engine: str = "auto") -> RunningCosts:
    reason = scan_reason(vehicles, cascade, scenario, delay, fold, engine)
    if reason is None:
        return native.fleet_costs(vehicles, cascade, scenario, delay, fold, scan_costs)
    if engine == "native":
        raise RemusValueError(f"engine = 'native' cannot run this fleet: {reason}")
    return scan_costs(vehicles, cascade, scenario, delay, fold)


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


def lay_out(vehicles, cascade: Cascade, scenario: Scenario, engine: str = "auto"):
    """`vehicles` where a jitted fleet function of `cascade` on `engine` should take them: on one device where
    the native kernel runs them (it spreads them over every core itself, `remus_jax.native.THREADS`),
    otherwise laid over every device (`spread_fleet`) for the `lax.scan` path."""
    reason = scan_reason(vehicles, cascade, scenario, fleet_delay_line(vehicles, scenario), cost_fold(scenario),
                         engine)
    return vehicles if reason is None else spread_fleet(vehicles)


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
    require_vehicle("vehicles", vehicles, batched=True)
    require_scenario("scenario", scenario)
    require_cascade("cascade", cascade, scenario.dt)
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
        index = padded_piece(start, size, total)
        chunk = shard(take(host, index), spread)
        costs = fleet_costs(chunk, cascade, scenario, delay, fold, engine)
        costs = jax.tree_util.tree_map(lambda leaf: np.asarray(leaf)[: stop - start], costs)
        pieces.append(costs._asdict() | {"stable": np.asarray(is_stable(RunningCosts(**costs._asdict())))})
        if on_chunk is not None:
            on_chunk(min(stop, last) - first, last - first)
    local = {name: np.concatenate([piece[name] for piece in pieces]) for name in pieces[0]}
    return gather_blocks(local, total)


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
        index = padded_piece(start, chunk_size, total)
        chunk = decimated_trajectories(take(vehicles, jnp.asarray(index)), cascade, scenario, delay, stride)
        pieces.append({name: np.asarray(value)[: min(chunk_size, total - start)] for name, value in chunk.items()})
    runs = {name: np.concatenate([piece[name] for piece in pieces]) for name in ENVELOPE_FIELDS}
    envelope = {name: np.percentile(values, percentiles, axis=0) for name, values in runs.items()}
    envelope["t"] = np.arange(0, scenario.num_steps, stride) * scenario.dt
    envelope["runs"] = runs
    return envelope
