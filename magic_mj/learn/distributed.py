"""Data-parallel training over devices and hosts with JAX's own sharding.

The environment batch (every array of the rollout state whose leading axis is the env or reset
pool axis) is sharded over a 1-D device mesh named "data"; parameters and optimizer state are
replicated. The whole update stays one jitted program: XLA's SPMD partitioner runs each device's
envs locally and inserts the all-reduce that averages gradients, so an update over N devices is
the same computation as over one (tests/learn/test_distributed.py checks it to float tolerance).

Multi-host: call `initialize(coordinator, num_processes, process_id)` (or with no arguments, for
the cluster auto-detection JAX supports: SLURM, Open MPI, TPU pods) before anything else touches
JAX; `jax.devices()` then spans all hosts, the mesh covers them, and only process 0 writes logs and
checkpoints (`is_writer()`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "data"


def initialize(
    coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None
) -> None:
    """jax.distributed.initialize with the CLI's flags (all None: auto-detect the cluster)."""
    kwargs = {}
    if coordinator is not None:
        kwargs["coordinator_address"] = coordinator
    if num_processes is not None:
        kwargs["num_processes"] = num_processes
    if process_id is not None:
        kwargs["process_id"] = process_id
    jax.distributed.initialize(**kwargs)


def is_writer() -> bool:
    return jax.process_index() == 0


def make_mesh(devices: Sequence[Any] | None = None) -> Mesh:
    devices = list(jax.devices() if devices is None else devices)
    return Mesh(np.array(devices), (AXIS,))


def shard_train_state(state: Any, mesh: Mesh, batch_sizes: Sequence[int]) -> Any:
    """Place a TrainState on `mesh`: leaves whose leading axis is one of `batch_sizes` (num_envs,
    reset pool size) are split over the devices, everything else is replicated."""
    n = mesh.devices.size
    for b in set(batch_sizes):
        if b % n:
            raise ValueError(f"the env batch ({b}) must divide evenly over the {n} devices of the mesh")
    sharded = NamedSharding(mesh, PartitionSpec(AXIS))
    replicated = NamedSharding(mesh, PartitionSpec())

    def place(x):
        if hasattr(x, "shape") and len(x.shape) >= 1 and x.shape[0] in batch_sizes and n > 1:
            return jax.device_put(x, sharded)
        return jax.device_put(x, replicated)

    rollout = jax.tree.map(place, state.rollout)
    rest = jax.tree.map(lambda x: jax.device_put(x, replicated), state.replace(rollout=None))
    return rest.replace(rollout=rollout)
