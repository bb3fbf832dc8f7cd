"""Spreading a batch (aircraft, Monte Carlo samples) over devices with jax.sharding.

On this 2-core CPU, XLA runs an elementwise batch on one core; two host devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=2``, set before JAX starts) with the batch
sharded over them use both, through the same code that uses several GPUs. The computation is
unchanged: GSPMD partitions the batch axis of every array, and the physics is elementwise over it.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def batch_mesh(devices=None) -> Mesh:
    """A one-dimensional mesh named ``"batch"`` over ``devices`` (default: all the program computes
    on, `ehsa_jax.distributed.devices`)."""
    from .distributed import devices as program_devices

    devices = program_devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("batch",))


def shard_batch(tree, mesh: Mesh):
    """Place every array of ``tree`` with its leading (batch) axis split over ``mesh``.

    The batch size must be a multiple of the number of devices.
    """
    n = mesh.devices.size

    def put(a):
        if a.shape[0] % n:
            raise ValueError(f"batch of {a.shape[0]} does not split over {n} devices; use a multiple of {n}")
        spec = PartitionSpec("batch", *([None] * (a.ndim - 1)))
        return jax.device_put(a, NamedSharding(mesh, spec))

    return jax.tree.map(put, tree)
