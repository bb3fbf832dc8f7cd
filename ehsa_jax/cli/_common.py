"""Shared pieces of the subcommands: user errors, argument validators, JAX start-up.

Nothing here imports JAX at import time: the host device count must be set before the XLA
backend starts, and ``ehsa-jax --help`` should not pay for the JAX import.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
import zipfile
from pathlib import Path

# Exit codes of every subcommand.
OK = 0
FAILED = 1  # the run completed and a check failed
USAGE = 2  # bad argument, missing or unreadable file, invalid configuration: nothing was computed
NON_FINITE = 3  # the run produced NaN or Inf results


class CliError(Exception):
    """A user error found by the command line: the message names the field or file, the value and what is allowed."""


class Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown after every option's help, descriptions printed as written.

    An option whose help already says its default in words (``(default: ...)``, for defaults
    computed at run time) and a required option get no second ``(default: None)``.
    """

    def _get_help_string(self, action):
        text = action.help or ""
        if "(default" in text or action.required:
            return text
        return super()._get_help_string(action)


def user_errors() -> tuple[type[BaseException], ...]:
    """Exception types that are the user's input, not a bug: reported in one line, exit code 2.

    The configuration and rig-file errors are only looked up once their modules are loaded (an
    exception of a module that was never imported cannot have been raised), so that this stays
    free of the JAX import.
    """
    types: list[type[BaseException]] = [CliError, OSError]
    for module, name in (("ehsa_jax.config", "ConfigError"), ("ehsa_jax.rig", "RigFileError"),
                         ("ehsa_jax.lock", "FolderInUseError")):
        mod = sys.modules.get(module)
        if mod is not None:
            types.append(getattr(mod, name))
    return tuple(types)


def describe(err: BaseException) -> str:
    """One-line message of a user error (an OSError names its file)."""
    if isinstance(err, OSError) and err.filename is not None:
        return f"{err.filename}: {err.strerror or err}"
    return str(err)


# ------------------------------------------------------------------------------------------
# argparse ``type=`` validators: the message says the value and what is allowed.


def int_at_least(lo: int, why: str = ""):
    """A ``type=`` converter for integers >= ``lo``; ``why`` explains the bound in the error."""

    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{v} is not allowed: must be >= {lo}{' (' + why + ')' if why else ''}")
        return v

    conv.__name__ = f"integer >= {lo}"
    return conv


def float_in(lo: float, hi: float, *, lo_open: bool = False, unit: str = ""):
    """A ``type=`` converter for finite floats in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""

    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(v) or v > hi or v < lo or (lo_open and v == lo):
            raise argparse.ArgumentTypeError(
                f"{v:g}{' ' + unit if unit else ''} is out of range {'(' if lo_open else '['}{lo:g}, {hi:g}]")
        return v

    conv.__name__ = "number"
    return conv


def name_list(text: str) -> list[str]:
    """Comma-separated names -> list (blank entries dropped); an empty list is refused."""
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated names")
    return names


def existing_file(text: str) -> Path:
    """A path that must name a readable file."""
    p = Path(text)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"file not found: {p}")
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"{p} is not a file")
    if not os.access(p, os.R_OK):
        raise argparse.ArgumentTypeError(f"{p} is not readable")
    return p


def rig_file(text: str) -> Path:
    """A readable ``.npz`` rig file: an npz is a zip archive (checked before numpy sees it)."""
    p = existing_file(text)
    if not zipfile.is_zipfile(p):
        raise argparse.ArgumentTypeError(
            f"{p} is not an npz rig file (not a zip archive); `ehsa-jax rig --out FILE.npz` writes one")
    return p


# ------------------------------------------------------------------------------------------
# One writer per output folder


@contextlib.contextmanager
def output_lock(*folders: Path, command: str | None = None, processes: bool = False):
    """Hold the lock of each output folder (`ehsa_jax.lock.FolderLock`, created if missing) while
    the ``with`` block writes them; released on leaving it, by an error or an interrupt too.
    ``command`` names the holder in a refused writer's message (e.g. ``ehsa-jax fleet``).

    A folder held by another running command raises `ehsa_jax.lock.FolderInUseError` (a user
    error: ``error: <folder> is in use by process <pid>``, exit 2) before anything is written. A
    stale lock (its holder was killed) is taken over with a note on stderr, and the temporary
    files of that holder's interrupted atomic writes (`ehsa_jax.io.remove_temporaries`) removed.

    ``processes``: the command may be one of several processes of JAX's multi-process runtime
    (`ehsa_jax.distributed`), which together are one writer: process 0 takes the locks and tells
    the others whether it got them (`ehsa_jax.distributed.from_process_0`); where it did not,
    every process stops with its error.
    """
    from .. import lock as L

    lead, multi = True, False
    if processes:
        import jax

        lead, multi = jax.process_index() == 0, jax.process_count() > 1
    with contextlib.ExitStack() as stack:
        refusal = None
        if lead:
            try:
                for folder in folders:
                    held = stack.enter_context(L.FolderLock(folder, command))
                    if held.previous:
                        _took_over(held)
            except (L.FolderInUseError, OSError) as err:
                if not multi:
                    raise
                refusal = describe(err)
                stack.close()
        if multi:
            from .. import distributed

            refusal = distributed.from_process_0("output lock", refusal or "") or None
            if refusal:
                raise CliError(refusal)
        yield


def _took_over(held) -> None:
    """Say which stale lock was taken over and clear its holder's temporary files."""
    import socket

    from .. import io

    prev = held.previous
    pid = prev.get("pid")
    print(f"note: {held.folder}: taking over the lock of process {pid} ({prev.get('command', '?')}), which ended "
          "without releasing it", file=sys.stderr)
    if isinstance(pid, int) and prev.get("host") == socket.gethostname():
        for p in io.remove_temporaries(held.folder, pid):
            print(f"note: removed {p}, an interrupted write of process {pid}", file=sys.stderr)


# ------------------------------------------------------------------------------------------
# JAX start-up: host devices, compilation cache, precision.


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/ehsa_jax/jax_cache``, or ``~/.cache/ehsa_jax/jax_cache``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ehsa_jax" / "jax_cache"


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask, which ``taskset`` narrows)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        return os.cpu_count() or 1


def add_jax_options(p: argparse.ArgumentParser, *, host_devices: bool = False) -> None:
    """Options of every subcommand that compiles: the persistent cache (and the host device count)."""
    g = p.add_argument_group("JAX")
    g.add_argument("--cache-dir", type=Path, default=default_cache_dir(),
                   help="persistent compilation cache: compiled functions are stored here and reused by later "
                        "runs of the same shapes")
    g.add_argument("--no-compile-cache", action="store_true", help="do not read or write the compilation cache")
    if host_devices:
        g.add_argument("--host-devices", type=int_at_least(1), default=None,
                       help="CPU devices to shard over (XLA host platform device count) (default: the count XLA_FLAGS "
                            "sets, else every core available to the process)")


def add_distributed_options(p: argparse.ArgumentParser) -> None:
    """Options that join JAX's multi-process runtime (`ehsa_jax.distributed.initialize`)."""
    g = p.add_argument_group("several processes (JAX's multi-process runtime; default: the JAX_COORDINATOR_ADDRESS, "
                             "JAX_NUM_PROCESSES and JAX_PROCESS_ID environment variables, else one process)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of process 0, which every process connects to")
    g.add_argument("--num-processes", type=int_at_least(1), default=None, help="number of processes")
    g.add_argument("--process-id", type=int_at_least(0), default=None, help="this process's number, 0 .. N-1")


_COUNT_FLAG = re.compile(r"--xla_force_host_platform_device_count=(\d+)")

# Functions compiling in less than this are not worth a cache entry; the campaign chunk and the
# simulate/calibration functions take seconds.
CACHE_MIN_COMPILE_S = 0.5


def start_jax(args, *, x64: bool = False):
    """Configure and import JAX for a subcommand; returns the ``jax`` module.

    Sets the XLA host device count (``args.host_devices``) in ``XLA_FLAGS`` first: XLA reads it
    when the backend starts, at the first device query or computation, so it must precede any
    of those (importing `ehsa_jax` or ``jax`` starts nothing). Then turns on the persistent
    compilation cache and float64 if asked.

    **Raises:** `CliError` when ``--host-devices N`` was given and the CPU backend has another
    device count (it was started before this call, or the platform is not the CPU).
    """
    asked = getattr(args, "host_devices", None)
    wants_devices = hasattr(args, "host_devices")
    if wants_devices:
        flags = os.environ.get("XLA_FLAGS", "")
        m = _COUNT_FLAG.search(flags)
        n = asked if asked is not None else (int(m.group(1)) if m else available_cores())
        flag = f"--xla_force_host_platform_device_count={n}"
        os.environ["XLA_FLAGS"] = _COUNT_FLAG.sub(flag, flags) if m else f"{flags} {flag}".strip()
    import jax

    if hasattr(args, "coordinator"):  # before the backend starts, as the host device count
        from .. import distributed

        try:
            distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        except ValueError as err:
            raise CliError(f"--num-processes / --process-id: {err}") from None

    cache = None if getattr(args, "no_compile_cache", True) else Path(args.cache_dir).expanduser()
    if cache is not None:
        try:
            cache.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            if cache != default_cache_dir():
                raise CliError(f"--cache-dir {cache}: cannot create it ({err.strerror}); pass another folder or "
                               "--no-compile-cache") from None
            # The default folder is a convenience: without it the run compiles as if uncached.
            print(f"warning: compilation cache off: cannot create {cache} ({err.strerror})", file=sys.stderr)
            cache = None
    if cache is not None:
        jax.config.update("jax_compilation_cache_dir", str(cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    if x64:
        jax.config.update("jax_enable_x64", True)
    if wants_devices:
        got = jax.local_device_count()
        platform = jax.default_backend()
        if asked is not None and (platform != "cpu" or got != asked):
            raise CliError(
                f"--host-devices {asked}: JAX has {got} {platform} device(s). The count only applies to the CPU "
                "backend and only before it starts (run ehsa-jax in a fresh process, and leave "
                "xla_force_host_platform_device_count out of XLA_FLAGS or make it agree)")
    return jax


def compiling(what: str) -> None:
    """Say what is about to compile (the first run of a shape compiles; later runs read the cache)."""
    print(f"compiling {what} (first run; cached afterwards)…", flush=True)


def non_finite(report: dict[str, float]) -> list[str]:
    """Names of the entries of ``report`` whose values are NaN or infinite."""
    return [k for k, v in report.items() if not math.isfinite(float(v))]
