"""Campaign checkpoints (orbax): save, list, restore, and the newest intact step of a folder.

`save_checkpoint(path, step, pytree)`, `restore_checkpoint(path, like, step=None)`, `all_steps`,
`latest_step` and `restore_latest_intact` wrap an orbax `CheckpointManager`; typed PRNG keys in the
pytree are stored as their key data and rebuilt with the key implementation of ``like``. A step is
committed by orbax's rename of its temporary folder, so a save killed midway leaves no step a
resume would read (docs/design.md, "Reliability").
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .errors import ConfigError

__all__ = ["CheckpointError", "save_checkpoint", "all_steps", "latest_step", "restore_checkpoint",
           "restore_latest_intact"]


class CheckpointError(ConfigError):
    """No intact checkpoint (or an unreadable ``campaign.json``) where a resume needs one; the message
    names the path and, for each damaged step, what failed. (A `ConfigError`, so that the command
    line reports it like any other bad input.)"""


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _unkey(tree):
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def _alone() -> bool:
    """Whether this is one process of several computing alone on its own devices
    (`distributed.independent`): its checkpoints are its own, saved and read without the other
    processes, and orbax, which refuses a host-local array in a multi-process program, gets NumPy."""
    from . import distributed

    return jax.process_count() > 1 and not distributed.is_multiprocess()


def _manager(path, create: bool, keep: int | None = None):
    import orbax.checkpoint as ocp

    options = dict(max_to_keep=keep, create=create)
    if _alone():
        me = jax.process_index()
        options["multiprocessing_options"] = ocp.options.MultiprocessingOptions(
            primary_host=me, active_processes={me}, barrier_sync_key_prefix=f"process-{me}")
    return ocp.CheckpointManager(os.path.abspath(os.fspath(path)), options=ocp.CheckpointManagerOptions(**options))


def save_checkpoint(path: str | os.PathLike, step: int, pytree, *, keep: int | None = None) -> None:
    """Save ``pytree`` (arrays; typed PRNG keys allowed) as checkpoint ``step`` under ``path``, blocking.

    An existing checkpoint of the same step is replaced (a resumed campaign re-saves its step).
    ``keep``: keep only the newest ``keep`` steps (None: all).

    Atomic as a whole, by orbax: a step is written to ``<step>.orbax-checkpoint-tmp`` and renamed to
    ``<step>`` once every file is written (its ``AtomicRenameTemporaryPath``), and `all_steps` lists
    only the integer-named folders, so a save killed midway leaves no step behind that a resume
    would read: the older steps stay, and orbax removes the leftover temporary folder when that step
    is saved again. (A replaced step is deleted before it is written again: a kill in that window
    falls back to the step before.)
    """
    import orbax.checkpoint as ocp

    with _manager(path, create=True, keep=keep) as m:
        if int(step) in m.all_steps():
            m.delete(int(step))
        tree = _unkey(pytree)
        if _alone():
            tree = jax.tree.map(np.asarray, tree)
        m.save(int(step), args=ocp.args.StandardSave(tree), force=True)
        m.wait_until_finished()


def all_steps(path: str | os.PathLike) -> list[int]:
    """The saved steps under ``path``, oldest first (empty without a directory).

    Read from the step folder names (an integer name per step, orbax's layout), so that a step whose
    files are damaged is still listed (and then reported by `restore_latest_intact`).
    """
    if not os.path.isdir(path):
        return []
    return sorted(int(n) for n in os.listdir(path) if n.isdigit() and os.path.isdir(os.path.join(path, n)))


def latest_step(path: str | os.PathLike) -> int | None:
    """The latest saved step under ``path``, or None if there is none (or no directory)."""
    steps = all_steps(path)
    return steps[-1] if steps else None


def restore_checkpoint(path: str | os.PathLike, like, step: int | None = None):
    """Restore a checkpoint into the structure, shapes and dtypes of ``like`` (the latest if ``step`` is None).

    ``like`` is a pytree of arrays (jax or NumPy; typed PRNG keys allowed) shaped as the saved one.

    **Raises:** `FileNotFoundError` when there is no checkpoint.
    """
    import orbax.checkpoint as ocp

    step = latest_step(path) if step is None else step
    if step is None:
        raise FileNotFoundError(f"no checkpoint under {path}")
    # A host (NumPy) leaf is read whole into every process, replicated over all devices: so a
    # checkpoint written by several processes (each its own shards) reads back in one process, and
    # the other way round; a jax.Array leaf is read into its own sharding; a process alone
    # (`_alone`) reads NumPy.
    alone = _alone()
    everywhere = NamedSharding(Mesh(np.asarray(jax.devices()), ("all",)), PartitionSpec())

    def abstract(x):
        if alone:
            return np.zeros(np.shape(x), x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype)
        if isinstance(x, jax.Array):
            return ocp.utils.to_shape_dtype_struct(x)
        x = np.asarray(x)
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=everywhere)

    with _manager(path, create=False) as m:
        restored = m.restore(int(step), args=ocp.args.StandardRestore(jax.tree.map(abstract, _unkey(like))))

    def back(ref, x):
        if _is_key(ref):
            return jax.random.wrap_key_data(x, impl=jax.random.key_impl(ref))
        return x if isinstance(ref, jax.Array) else np.asarray(x)

    return jax.tree.map(back, like, restored)


def restore_latest_intact(path: str | os.PathLike, like, *, check=None):
    """Restore the newest checkpoint under ``path`` that reads back whole, trying steps newest first.

    **Arguments:**
    - ``like``: the pytree to restore into (`restore_checkpoint`), or a function ``step -> like``
      when the shapes depend on the step (a campaign's results grow with the flights).
    - ``check``: optional ``check(step, tree)`` that raises when a restored tree is not consistent
      (e.g. its flight counter differs from the step); a failing step counts as damaged.

    **Returns:** ``(step, tree, skipped)``, ``skipped`` a list of ``(step, reason)`` for the newer
    steps that could not be restored.

    **Raises:** `CheckpointError` naming ``path`` and every damaged step with its reason, when no
    step is intact (or there is none, or ``path`` is a file).
    """
    if os.path.exists(path) and not os.path.isdir(path):
        raise CheckpointError(f"{path}: is a file, not a checkpoint folder")
    steps = all_steps(path)
    if not steps:
        raise CheckpointError(f"{path}: no checkpoint to resume from")
    skipped = []
    for step in reversed(steps):
        try:
            tree = restore_checkpoint(path, like(step) if callable(like) else like, step)
            if check is not None:
                check(step, tree)
        except Exception as err:  # noqa: BLE001 - orbax, tensorstore, json and OS errors all mean "damaged"
            text = str(err).strip().splitlines()
            skipped.append((step, f"{type(err).__name__}: {text[0][:300] if text else ''}"))
            continue
        return step, tree, skipped
    detail = "; ".join(f"step {s}: {r}" for s, r in skipped)
    raise CheckpointError(f"{path}: no intact checkpoint (every step failed to restore: {detail})")
