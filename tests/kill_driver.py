"""Run ``ehsa-jax`` in this process and SIGKILL it at one chosen instant of one write.

    python tests/kill_driver.py HOOK OUT SUBCOMMAND ARGS...

``OUT`` is the command's output folder; ``HOOK`` is ``kind:target``, the target relative to ``OUT``:

- ``checkpoint:<folder>/<step>``: in the orbax save of checkpoint ``step`` under ``<folder>``, after
  every file of the step is written and before orbax renames its temporary folder into place;
- ``dataset:<path>.h5``: in the dataset write of ``<path>.h5``, after the first three blocks of the
  temporary HDF5 file; what the run was about to write is first written whole beside ``OUT`` as
  ``uninterrupted-<stem>.h5``, as a reference;
- ``write:<path>``: in the atomic write of ``<path>`` (`ehsa_jax.io.atomic_write`), after the whole
  temporary file is written and before it is synced and renamed over ``<path>``.

Used by the kill tests (tests/test_kill_resume.py, tests/test_study_resume.py).
"""

import os
import signal
import sys

hook, out, argv = sys.argv[1], sys.argv[2], sys.argv[3:]
kind, _, target = hook.partition(":")


def die():
    os.kill(os.getpid(), signal.SIGKILL)


def same(a, b):
    return os.path.realpath(str(a)) == os.path.realpath(str(b))


if kind == "checkpoint":
    from orbax.checkpoint._src.path import atomicity

    folder, step = os.path.split(target)
    real_finalize = atomicity.AtomicRenameTemporaryPath.finalize

    async def finalize(self):
        tmp = self.get()
        if same(tmp.parent, os.path.join(out, folder)) and tmp.name.startswith(step + "."):
            die()
        return await real_finalize(self)

    atomicity.AtomicRenameTemporaryPath.finalize = finalize
elif kind == "dataset":
    import h5py

    from ehsa_jax import io

    real_write, real_create = io._write_hdf5, h5py.Group.create_dataset
    where = os.path.dirname(os.path.join(out, target))
    stem = os.path.splitext(os.path.basename(target))[0]

    def write(path, ds, compression):
        if os.path.basename(path).startswith(f".{stem}{io.TEMPORARY_TAG}") and same(os.path.dirname(path), where):
            real_write(os.path.join(os.path.dirname(out), f"uninterrupted-{stem}.h5"), ds, compression)
            seen = []

            def create(self, *a, **kw):
                seen.append(a[0] if a else kw.get("name"))
                if len(seen) == 4:  # three blocks of the new file written
                    self.file.flush()
                    die()
                return real_create(self, *a, **kw)

            h5py.Group.create_dataset = create
        return real_write(path, ds, compression)

    io._write_hdf5 = write
elif kind == "write":
    from ehsa_jax import io

    real_fsync = io._fsync_path
    goal = os.path.join(out, target)
    stem = os.path.splitext(os.path.basename(goal))[0]

    def fsync(path, *, directory=False):
        name = os.path.basename(str(path))
        if not directory and name.startswith(f".{stem}{io.TEMPORARY_TAG}") and same(os.path.dirname(str(path)),
                                                                                    os.path.dirname(goal)):
            die()  # the temporary file whole, the target not yet replaced
        return real_fsync(path, directory=directory)

    io._fsync_path = fsync
elif kind:
    sys.exit(f"kill_driver: unknown hook kind {kind!r} (checkpoint, dataset, write)")

from ehsa_jax.cli import main  # noqa: E402  (after the hooks are in place)

sys.exit(main(argv))
