"""One writer per output folder: a lock file that a second command on the same folder is refused by.

`FolderLock` (a context manager) holds ``<folder>/ehsa-jax.lock`` for as long as a command writes
the folder. The file records the holder (``pid``, ``host``, ``started``, ``command``, JSON); the
lock itself is an exclusive ``fcntl.flock`` on it, which the kernel drops when the holder ends in
any way, SIGKILL and a crash included. So:

- a second writer finds the lock held and is refused with `FolderInUseError`
  (``<folder> is in use by process <pid> ...``) before it writes anything;
- a lock file left by a killed run (its flock gone with its process) is stale: the next writer
  takes it over, and `FolderLock.previous` says whose it was (``--resume`` after a SIGKILL works);
- on leaving the ``with`` block (a normal end, an exception, ``KeyboardInterrupt``) the file is
  removed, then the lock dropped.

Where the file system refuses ``flock`` (some network or FUSE file systems), the recorded holder
decides instead: a live process of this host, or a process of another host (whose liveness cannot
be seen from here), holds the folder; a dead process of this host left a stale lock. That fallback
cannot exclude two writers that both find a stale lock at the same instant.

Standard library only (it imports no JAX).
"""

from __future__ import annotations

import datetime
import errno
import fcntl
import json
import os
import socket
import sys
from pathlib import Path

LOCK_NAME = "ehsa-jax.lock"
_NO_FLOCK = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EINVAL, errno.ENOSYS}


class FolderInUseError(Exception):
    """Another process holds the lock of an output folder; the message names the folder and the holder."""

    def __init__(self, folder: Path, holder: dict):
        self.folder, self.holder = folder, holder
        pid, host = holder.get("pid", "?"), holder.get("host", "?")
        detail = ", ".join(str(x) for x in (
            f"host {host}" if host != socket.gethostname() else None,
            holder.get("command"), f"started {holder['started']}" if holder.get("started") else None) if x)
        super().__init__(f"{folder} is in use by process {pid}" + (f" ({detail})" if detail else "")
                         + f"; wait for it to end or write elsewhere (lock file {folder / LOCK_NAME})")


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host is running (a zombie counts as ended)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def _read_holder(fd: int) -> dict:
    os.lseek(fd, 0, os.SEEK_SET)
    raw = b""
    while chunk := os.read(fd, 65536):
        raw += chunk
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return d if isinstance(d, dict) else {}


class FolderLock:
    """The lock of output folder ``folder`` (module doc), created if missing.

    ``command``: what holds it, recorded for the message of a refused writer (default the
    command line). On entering, `previous` is the record of a stale lock that was taken over
    (None if there was none).

    **Raises** (on entering): `FolderInUseError` when another live process holds it; `OSError`
    when the folder cannot be created or the lock file written.
    """

    def __init__(self, folder: str | os.PathLike, command: str | None = None):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.command = command if command is not None else " ".join(
            [Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python", *sys.argv[1:]])
        self.previous: dict | None = None
        self._fd: int | None = None

    def __enter__(self) -> "FolderLock":
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> "FolderLock":
        """Take the lock (`FolderLock`); returns ``self``."""
        if self.held:
            raise RuntimeError(f"{self.path}: already held by this FolderLock")
        self.folder.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                if not self._lock(fd):
                    raise FolderInUseError(self.folder, _read_holder(fd))
                try:  # the file may have been removed (a holder that just ended) between open and lock
                    same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
                self.previous = _read_holder(fd) or None  # a record left behind: its writer was killed
                record = dict(pid=os.getpid(), host=socket.gethostname(),
                              started=datetime.datetime.now().isoformat(timespec="seconds"), command=self.command)
                os.ftruncate(fd, 0)
                os.pwrite(fd, json.dumps(record).encode("utf-8"), 0)
                os.fsync(fd)
            except BaseException:
                os.close(fd)
                raise
            self._fd = fd
            return self

    @staticmethod
    def _lock(fd: int) -> bool:
        """Whether the lock on open file ``fd`` is ours now (flock, else the holder's record)."""
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            return False
        except OSError as err:
            if err.errno not in _NO_FLOCK:
                raise
        holder = _read_holder(fd)  # no file system lock: the record decides
        if not holder:
            return True
        if holder.get("host") != socket.gethostname():
            return False
        pid = holder.get("pid")
        return not (isinstance(pid, int) and pid != os.getpid() and pid_alive(pid))

    def release(self) -> None:
        """Remove the lock file, then drop the lock (nothing if not held)."""
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self._fd)
            self._fd = None
