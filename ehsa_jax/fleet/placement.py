"""Where a campaign's arrays live: the mesh of its devices and the placement of each array on it.

**Devices.** With several devices (GPUs, or CPU host devices from
``XLA_FLAGS=--xla_force_host_platform_device_count=N``, which ``ehsa-jax --host-devices`` sets) the
aircraft axis is sharded over a `ehsa_jax.sharding.batch_mesh` (`campaign_mesh`: the largest number
of devices that divides the aircraft flown); where no device count above one divides them (3
faulty aircraft on 2 devices), the state stays replicated on every device (`place`). Either way
the scenarios of the usage/fault phase are generated with the chunk's flights split over the mesh
(`over_flights`: each device scans its share of the flights, all aircraft vmapped), so no device
idles whatever the number of aircraft, where the devices divide the flights generated (otherwise
they are generated unsharded); the growth scan and the flattened record batches (aircraft ×
flights × records, `constrain`) follow the aircraft. Every device vmaps all the aircraft, so the
usage/fault phase is bit-identical however it is sharded; every other computation is per aircraft
or per record, so the sharded campaign equals the unsharded one to float32 round-off in the
features of the record batches, whose per-device size differs (tests/test_fleet.py). The
measured figures are in docs/design.md ("Scale").

**Several processes** (JAX's multi-process runtime, `ehsa_jax.distributed`; `ehsa_jax.cli.fleet`
says how to launch). The mesh spans every process's devices; each array is placed from a host
copy that every process holds (`ehsa_jax.distributed.put`), each process placing the shards of its
own devices. Each chunk's results and the fault status that decides the schedule are gathered to
every process (`ehsa_jax.distributed.host`: the results are features, kilobytes per
aircraft-flight), so every process takes the same decisions. With the same total device count the
result is bit-identical to one process's (tests/test_distributed.py).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .. import distributed as DIST
from ..sharding import batch_mesh
from .config import CampaignConfig


def campaign_mesh(cfg: CampaignConfig, n_aircraft: int | None = None):
    """The mesh a campaign of ``n_aircraft`` (default the fleet) is sharded over (None for one
    device, or when ``cfg.shard`` is false): the largest device count dividing the aircraft, whose
    axis is then sharded; where that is one device (3 aircraft on 2 devices), every device, with the
    aircraft replicated and the flattened record batches sharded (`constrain`). Under several
    processes, every process's devices (`ehsa_jax.distributed.devices`: this process's alone
    inside `ehsa_jax.distributed.independent`)."""
    devices = DIST.devices()
    n = len(devices)
    n_aircraft = cfg.aircraft if n_aircraft is None else n_aircraft
    if DIST.is_multiprocess():  # every process's devices take part (the state replicated where they do not divide)
        return batch_mesh(devices)
    if not cfg.shard or n < 2:
        return None
    d = max(k for k in range(1, n + 1) if n_aircraft % k == 0)
    return batch_mesh(devices[:d] if d > 1 else devices)


def _batch_spec(ndim: int) -> PartitionSpec:
    return PartitionSpec("batch", *([None] * (ndim - 1)))


def place(tree, n_aircraft: int, mesh):
    """Shard leaves with a leading aircraft axis over ``mesh`` (when it divides them), replicate the
    others (across processes too: `ehsa_jax.distributed.put`); without a mesh, everything on the
    first device."""
    if mesh is None:
        dev = DIST.devices()[0]
        return jax.tree.map(lambda a: jax.device_put(a, dev), tree)
    put = DIST.put if DIST.is_multiprocess() else jax.device_put

    def one(a):
        if a.ndim >= 1 and a.shape[0] == n_aircraft and n_aircraft % mesh.devices.size == 0:
            return put(a, NamedSharding(mesh, _batch_spec(a.ndim)))
        return put(a, NamedSharding(mesh, PartitionSpec()))

    return jax.tree.map(one, tree)


def constrain(tree, mesh):
    """Inside a jitted function: shard the leading axis of every array of ``tree`` over ``mesh``
    (no-op without a mesh; an axis the mesh does not divide is left to the compiler)."""
    if mesh is None:
        return tree

    def c(a):
        if a.ndim == 0 or a.shape[0] % mesh.devices.size:
            return a
        return jax.lax.with_sharding_constraint(a, NamedSharding(mesh, _batch_spec(a.ndim)))

    return jax.tree.map(c, tree)


def over_flights(fn, mesh, n_flights: int):
    """``fn(keys, flights)`` (leading axis: the flights) with the flights split over ``mesh``
    (`jax.shard_map`) where the mesh divides ``n_flights``; ``fn`` itself otherwise."""
    if mesh is None or n_flights % mesh.devices.size:
        return fn
    spec = PartitionSpec("batch")
    return jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)


def subset_aircraft(tree, members, n_aircraft: int):
    """The aircraft ``members`` (0-based indices) of every leaf with a leading aircraft axis of
    length ``n_aircraft``; other leaves (the flight index) unchanged."""
    idx = np.asarray(members)

    def take(a):
        return a[idx] if getattr(a, "ndim", 0) >= 1 and a.shape[0] == n_aircraft else a

    return jax.tree.map(take, tree)
