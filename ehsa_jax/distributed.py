"""Sweeps larger than one machine: JAX's multi-process runtime, the batch sharded over every process.

A Monte Carlo sweep or a fleet campaign that outgrows one machine runs as N copies of the same
program, one per machine (or per core), joined by `jax.distributed.initialize`; nothing of ours
schedules them. Every process builds the same global batch description from the same seed, the
batch axis is sharded over a mesh of all processes' devices (`global_mesh`), each process
computes the rows on its own devices, and writes its own part (`local_rows`, `local_part`), which
one process can read back and join.

Launch (one line per process; on CPU each process has its own host devices):

    JAX_COORDINATOR_ADDRESS=host0:12345 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=0 python sweep.py
    JAX_COORDINATOR_ADDRESS=host0:12345 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=1 python sweep.py

or the arguments of `initialize` (the CLI's ``--coordinator``, ``--num-processes``,
``--process-id``). Under Slurm or Open MPI, JAX detects all three itself. The CPU backend needs
a collectives implementation for multi-process programs: `initialize` selects gloo.

The physics is elementwise over the batch, so a multi-process run computes the same numbers as a
single-process one up to the batch-partition effect of XLA's vectorisation (last-bit differences
in float64; in float32 the ADC quantisation can amplify them, see `ehsa_jax.fleet`).

**Whole items per process** (`independent`, `share`): a sweep of independent items (the seeds of
``ehsa-jax run --seeds``) runs item j on process j mod N, each process alone on its own devices,
the runtime used only to wait for the others (`barrier`) before one process gathers the results
from the files they wrote. Inside `independent`, `is_multiprocess` is false, `devices` are this
process's, `is_lead` is true on every process and `barrier` / `from_process_0` do nothing, so code
written for one process (a fleet campaign, its checkpoints) runs unchanged on each.
"""

from __future__ import annotations

import contextlib
import itertools
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> bool:
    """Join the multi-process runtime, if asked to; returns whether this program is multi-process.

    Arguments default to ``JAX_COORDINATOR_ADDRESS`` (``host:port``), ``JAX_NUM_PROCESSES`` and
    ``JAX_PROCESS_ID``; with none of them set and no cluster environment, nothing is done (a
    single-process run). Must be called before any JAX computation.
    """
    coordinator = coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS")
    if num_processes is None and os.environ.get("JAX_NUM_PROCESSES"):
        num_processes = int(os.environ["JAX_NUM_PROCESSES"])
    if process_id is None and os.environ.get("JAX_PROCESS_ID"):
        process_id = int(os.environ["JAX_PROCESS_ID"])
    if coordinator is None and num_processes is None and process_id is None:
        return False
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"num_processes = {num_processes}: must be >= 1")
    if process_id is not None and num_processes is not None and not 0 <= process_id < num_processes:
        raise ValueError(f"process_id = {process_id}: must be in [0, {num_processes - 1}]")
    # Affects the CPU client only (asking for the backend here would start it too early).
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id)
    return jax.process_count() > 1


def global_mesh() -> Mesh:
    """A one-dimensional mesh named ``"batch"`` over every device of every process (whatever
    `independent` says)."""
    return Mesh(np.asarray(jax.devices()), ("batch",))


def _sharding(mesh: Mesh, ndim: int) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec("batch", *([None] * (ndim - 1))))


_ALONE = False  # inside `independent`


def is_multiprocess() -> bool:
    """Whether this program computes as one of several processes of JAX's multi-process runtime
    (false inside `independent`)."""
    return not _ALONE and jax.process_count() > 1


def devices() -> list:
    """The devices this program computes on: every process's (`jax.devices`), or this process's own
    inside `independent`."""
    return jax.local_devices() if _ALONE else jax.devices()


def is_lead() -> bool:
    """Whether this process writes the files its processes share: process 0, or every process
    inside `independent` (each writes its own items' files)."""
    return _ALONE or jax.process_index() == 0


@contextlib.contextmanager
def independent():
    """Within the block, each process of the multi-process runtime computes alone on its own
    devices (module doc, "Whole items per process"); nothing changes in a single process."""
    global _ALONE
    before, _ALONE = _ALONE, jax.process_count() > 1
    try:
        yield
    finally:
        _ALONE = before


def share(items) -> list:
    """This process's share of ``items`` for `independent` work: item j on process j mod N."""
    items = list(items)
    return items[jax.process_index()::jax.process_count()]


def put(a, sharding):
    """A global array of ``sharding`` from ``a``: a host array that every process holds whole, or a
    jax.Array (returned as is when it has that sharding already, gathered first when it is spread
    over processes). Each process places only the parts of its own devices; typed PRNG keys are
    placed through their key data."""
    if isinstance(a, jax.Array) and a.sharding == sharding:
        return a
    if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
        impl = jax.random.key_impl(a)
        return jax.random.wrap_key_data(put(jax.random.key_data(a), sharding), impl=impl)
    h = _whole(a)
    return jax.make_array_from_callback(h.shape, sharding, lambda idx: h[idx])


def _whole(a) -> np.ndarray:
    """One array whole on this process (an all-gather when its shards are spread over processes)."""
    if isinstance(a, jax.Array) and not a.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(a, tiled=True))
    return np.asarray(a)


def host(tree):
    """Every array of ``tree`` whole, as NumPy, on every process: an all-gather across processes for
    the arrays spread over them (every process must call it, with the same tree), a plain copy for
    the others. Typed PRNG keys come back as keys (on the default device)."""

    def one(a):
        if isinstance(a, jax.Array) and jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(_whole(jax.random.key_data(a)), impl=jax.random.key_impl(a))
        return _whole(a)

    return jax.tree.map(one, tree)


def process_rows(n: int, process: int | None = None, count: int | None = None) -> slice:
    """The contiguous share of ``n`` rows that ``process`` (default this one) of ``count`` (default
    all) writes: ``np.array_split`` order, the first ``n mod count`` processes one row more."""
    process = jax.process_index() if process is None else process
    count = jax.process_count() if count is None else count
    size, extra = divmod(n, count)
    start = process * size + min(process, extra)
    return slice(start, start + size + (process < extra))


_BARRIERS = itertools.count()


def barrier(name: str, timeout_s: float = 3600.0) -> None:
    """Wait until every process has reached the barrier ``name`` (nothing in a single process).

    Through the coordination service of `initialize`, not a collective: the CPU collectives give a
    peer 30 s to join, which a process still compiling (while another found the compiled function
    in its cache) overruns. Every process must pass the same barriers in the same order. Nothing
    inside `independent` either (each process is then alone).
    """
    if is_multiprocess():
        from jax._src import distributed as _state

        _state.global_state.client.wait_at_barrier(f"ehsa_jax {next(_BARRIERS)}: {name}", int(timeout_s * 1000))


def from_process_0(name: str, value: str | None = None, timeout_s: float = 600.0) -> str:
    """Process 0's ``value`` (a string) on every process: process 0 passes it, the others pass
    nothing and wait for it, through the coordination service of `initialize` (no collective, so
    no computation has to be compiled first). A single process returns ``value``. Every process
    must make the same calls in the same order."""
    if not is_multiprocess():
        return "" if value is None else value
    from jax._src import distributed as _state

    client = _state.global_state.client
    key = f"ehsa_jax value {next(_BARRIERS)}: {name}"
    if jax.process_index() == 0:
        client.key_value_set(key, "" if value is None else value)
        return "" if value is None else value
    return client.blocking_key_value_get(key, int(timeout_s * 1000))


def shard_global(tree, mesh: Mesh):
    """Global arrays from host arrays that every process holds whole, leading (batch) axis split.

    Each process places only the rows of its own devices; the batch must be a multiple of the
    number of devices in ``mesh``. Typed PRNG keys are placed through their key data.
    """
    n = mesh.devices.size

    def one(a):
        if a.shape[0] % n:
            raise ValueError(f"batch of {a.shape[0]} does not split over {n} devices; use a multiple of {n}")
        return put(a, _sharding(mesh, a.ndim))

    return jax.tree.map(one, tree)


def local_rows(tree) -> slice:
    """The rows of the leading axis held by this process's devices, as one contiguous slice."""
    leaf = jax.tree.leaves(tree)[0]
    starts, stops = [], []
    for s in leaf.addressable_shards:
        sl = s.index[0]
        starts.append(sl.start or 0)
        stops.append(leaf.shape[0] if sl.stop is None else sl.stop)
    return slice(min(starts), max(stops))


def local_part(tree):
    """This process's rows of every global array of ``tree``, as NumPy arrays (in row order)."""

    def part(a):
        if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            a = jax.random.key_data(a)
        shards = sorted(a.addressable_shards, key=lambda s: s.index[0].start or 0)
        return np.concatenate([np.asarray(s.data) for s in shards], axis=0)

    return jax.tree.map(part, tree)
