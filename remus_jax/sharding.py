"""A fleet laid over devices and processes: XLA host devices for the lax.scan path, and blocks of vehicles
per process, gathered back on every process."""

from __future__ import annotations


import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from remus_jax.plants.depth_plane import Vehicle
from remus_jax.uncertainty import batch_size
from remus_jax.validation import RemusValueError


def shard(tree, devices: int):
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
    return shard(vehicles, devices) if batch_size(vehicles) % devices == 0 else vehicles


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
