"""Datasets (HDF5, N-CMAPSS layout), atomic writes and the readers of text files.

The file schema (blocks ``W``, ``X_s``, ``X_v``, ``T``, ``Y``, ``A`` per split with their ``*_var``
names and ``units``, the ``flights/`` table, ``raw/``, the attributes) is docs/dataset.md.

**In memory** a file is a `Dataset`: two `Split`s of 2-D NumPy arrays, the column names, the
flight table, optional raw arrays and the attributes; `read_dataset(write_dataset(ds))` returns
equal arrays. `make_dataset` builds one from all rows by moving the rows of the test aircraft into
the test split; `flight_table` flattens per-(aircraft, flight) figures into the ``flights/`` table.

**Checkpoints** (`ehsa_jax.checkpoints`, re-exported here): `save_checkpoint`, `restore_checkpoint`,
`restore_latest_intact`, `all_steps`, `latest_step` and `CheckpointError`.

**Atomic writes**: every file the package writes goes through `atomic_write` (or
`atomic_write_text`): the content is written to a temporary file in the same folder, flushed to
disk and renamed over the target, so that a reader (or a run killed mid-write and resumed) finds
the previous file or the new one, whole, never a part (docs/design.md, "Reliability").
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import h5py
import numpy as np

from .checkpoints import CheckpointError as CheckpointError
from .checkpoints import all_steps as all_steps
from .checkpoints import latest_step as latest_step
from .checkpoints import restore_checkpoint as restore_checkpoint
from .checkpoints import restore_latest_intact as restore_latest_intact
from .checkpoints import save_checkpoint as save_checkpoint
from .errors import ConfigError

W_VARS: tuple[str, ...] = (
    "alt_m", "mach", "qbar_pa", "tas_m_s", "k_load_n_m", "f_dist_n", "t_fluid_k", "t_amb_k",
    "p_supply_pa", "p_return_pa", "phase",
)
from .faults.base import T_VARS as T_VARS  # noqa: E402  (the fields of faults.FaultState)
Y_VARS: tuple[str, ...] = ("rul_fh",)
A_VARS: tuple[str, ...] = ("unit", "actuator", "flight", "hs", "source", "window", "time_s")
"""Default column names; ``unit`` is the aircraft (N-CMAPSS calls the engine a unit)."""

BLOCKS: tuple[str, ...] = ("W", "X_s", "X_v", "T", "Y", "A")
NAME_LEN = 20


class DatasetError(ConfigError):
    """A dataset file cannot be read: missing, not HDF5, a block missing or inconsistent, or
    non-finite values where they are not allowed. The message names the file and the item.
    (A `ConfigError`, so that the command line reports it like any other bad input.)"""


# ----------------------------------------------------------------------------------------------
# Atomic writes
# ----------------------------------------------------------------------------------------------

TEMPORARY_TAG = ".tmp-"
"""Marks the temporary files of `atomic_write`: ``.<stem>.tmp-<pid>-<hex><suffix>`` beside the target."""


def temporary_path(path: str | os.PathLike, pid: int | None = None) -> Path:
    """A fresh temporary name for ``path`` in its folder: hidden, tagged with the writing process's
    id (``pid``, default this process) and a random part, ending in the target's suffix (so that a
    writer that picks the format by the suffix, as matplotlib does, writes the right one)."""
    path = Path(path)
    pid = os.getpid() if pid is None else pid
    return path.with_name(f".{path.stem}{TEMPORARY_TAG}{pid}-{secrets.token_hex(4)}{path.suffix}")


def _fsync_path(path: str | os.PathLike, *, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, write: Callable[[Path], Any]) -> Path:
    """Write the file ``path`` atomically: ``write(tmp)`` writes the whole content to ``tmp``, a
    `temporary_path` in the same folder; ``tmp`` is then flushed to disk (fsync), renamed over
    ``path`` (``os.replace``: atomic within one file system) and the folder entry synced.

    A reader sees the previous file or the new one, whole, never a part. When ``write`` raises
    (``KeyboardInterrupt`` included) the temporary file is removed, ``path`` is left as it was and
    the exception propagates. A process killed outright (SIGKILL, power loss) mid-write leaves
    ``path`` as it was and its temporary file behind (`remove_temporaries` clears them). A
    symbolic link at ``path`` is followed: its target is replaced.

    **Returns:** ``path``.
    """
    path = Path(path)
    if path.is_symlink():
        path = path.resolve()
    tmp = temporary_path(path)
    try:
        write(tmp)
        _fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_path(path.parent, directory=True)
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """`atomic_write` of ``data``."""
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            f.write(data)

    return atomic_write(path, write)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """`atomic_write` of ``text``, UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def remove_temporaries(folder: str | os.PathLike, pid: int) -> list[Path]:
    """Delete the temporary files that process ``pid`` left under ``folder`` (its subfolders
    included) when it was killed mid-`atomic_write`; returns them. Only for a process that is no
    longer running: a running one may still be writing them."""
    gone = []
    for p in Path(folder).rglob(f".*{TEMPORARY_TAG}{int(pid)}-*"):
        if p.is_file():
            p.unlink(missing_ok=True)
            gone.append(p)
    return gone


# ----------------------------------------------------------------------------------------------
# Reading text files
# ----------------------------------------------------------------------------------------------


def read_text(path: str | os.PathLike, what: str, error: type[Exception] = ConfigError) -> str:
    """The UTF-8 text of the file ``path`` (a ``what``, e.g. ``"TOML file"``, for the messages).

    **Raises:** ``error`` (default `ConfigError`) naming the path when it is missing, a directory,
    unreadable, not UTF-8 text (``<path>: not a UTF-8 <what>``: a binary file) or empty (nothing
    but white space).
    """
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: is a directory, not a {what}")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such file (a {what} is expected)") from None
    except OSError as err:
        raise error(f"{path}: cannot be read ({err.strerror or err})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise error(f"{path}: not a UTF-8 {what}") from None
    if not text.strip():
        raise error(f"{path}: empty file (a {what} is expected)")
    return text


def read_json(path: str | os.PathLike, what: str = "JSON file", error: type[Exception] = ConfigError) -> Any:
    """The parsed JSON of the file ``path``: `read_text`, then ``error`` naming the path and the
    parser's message when it is not valid JSON."""
    text = read_text(path, what, error)
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise error(f"{path}: not valid JSON ({err})") from None


# Unit of a column from its name: explicit names first, then the longest matching suffix (a trailing
# actuator index ``_1`` / ``_2`` is ignored). "-" = dimensionless or a count/index.
_UNIT_NAMES = {"rul_fh": "h", "mach": "-", "phase": "-", "demag": "-", "unit": "-", "hs": "-"}
_UNIT_SUFFIXES = (
    ("_n_per_m", "N/m"), ("_n_m", "N/m"), ("_m_s", "m/s"), ("_m_a", "m/A"), ("_hours", "h"), ("_pct", "%"),
    ("_pa", "Pa"), ("_fh", "h"), ("_h", "h"), ("_s", "s"), ("_k", "K"), ("_n", "N"), ("_a", "A"), ("_m", "m"),
)


def unit_of(name: str) -> str:
    """The SI unit of a column named ``name`` (naming rule: the unit is the name's suffix, e.g.
    ``dp_mean_pa`` → ``Pa``, ``gain_m_a`` → ``m/A``, ``rul_fh`` → ``h`` (flight hours), ``*_pct`` → ``%``);
    ``"-"`` for dimensionless columns, counts and indices."""
    base = name[:-2] if len(name) > 2 and name[-2] == "_" and name[-1].isdigit() else name
    if base in _UNIT_NAMES:
        return _UNIT_NAMES[base]
    for suffix, unit in _UNIT_SUFFIXES:
        if base.endswith(suffix):
            return unit
    return "-"


def column_units(names: Sequence[str]) -> tuple[str, ...]:
    """`unit_of` for every name."""
    return tuple(unit_of(n) for n in names)


@dataclass(frozen=True)
class Split:
    """One N-CMAPSS split: the six blocks as 2-D arrays with the same number of rows n."""

    W: np.ndarray  # (n, n_W)
    X_s: np.ndarray  # (n, n_Xs)
    X_v: np.ndarray  # (n, n_Xv)
    T: np.ndarray  # (n, n_T)
    Y: np.ndarray  # (n, 1)
    A: np.ndarray  # (n, n_A)

    @property
    def n_rows(self) -> int:
        return self.W.shape[0]


@dataclass(frozen=True)
class Dataset:
    """A fleet dataset in the N-CMAPSS layout (module doc)."""

    dev: Split
    test: Split
    W_var: tuple[str, ...] = W_VARS
    X_s_var: tuple[str, ...] = ()
    X_v_var: tuple[str, ...] = ()
    T_var: tuple[str, ...] = T_VARS
    Y_var: tuple[str, ...] = Y_VARS
    A_var: tuple[str, ...] = A_VARS
    flights: dict[str, np.ndarray] = field(default_factory=dict)
    raw: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    units: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Per-column units of each block (block name → one unit per column) and of the flight table
    (``"flights/<column>"`` → unit); missing entries default to `column_units` of the names."""

    def __post_init__(self):
        units = dict(self.units)
        for block in BLOCKS:
            units.setdefault(block, column_units(getattr(self, f"{block}_var")))
        for k in self.flights:
            units.setdefault(f"flights/{k}", unit_of(k))
        object.__setattr__(self, "units", units)

    def column(self, split: str, block: str, name: str) -> np.ndarray:
        """One column of a block, by name: ``ds.column("dev", "A", "unit")``."""
        names = getattr(self, f"{block}_var")
        return getattr(getattr(self, split), block)[:, names.index(name)]


def _check(ds: Dataset) -> None:
    for block in BLOCKS:
        names = getattr(ds, f"{block}_var")
        for n in names:
            if not n.isascii() or len(n) > NAME_LEN or not n:
                raise ValueError(f"{block}_var name {n!r} must be 1 to {NAME_LEN} ASCII characters (N-CMAPSS U20)")
        if len(set(names)) != len(names):
            raise ValueError(f"{block}_var has duplicate names: {names}")
        for split in ("dev", "test"):
            a = getattr(getattr(ds, split), block)
            if a.ndim != 2 or a.shape[1] != len(names):
                raise ValueError(f"{block}_{split} has shape {a.shape}, expected (n, {len(names)}) for {block}_var")
    for split in ("dev", "test"):
        s = getattr(ds, split)
        rows = {b: getattr(s, b).shape[0] for b in BLOCKS}
        if len(set(rows.values())) != 1:
            raise ValueError(f"blocks of split {split!r} have different row counts: {rows}")
    lengths = {k: np.shape(v)[0] for k, v in ds.flights.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"flight-table columns have different lengths: {lengths}")
    for block in BLOCKS:
        if len(ds.units[block]) != len(getattr(ds, f"{block}_var")):
            raise ValueError(f"units of block {block} has {len(ds.units[block])} entries for "
                             f"{len(getattr(ds, f'{block}_var'))} columns")


def make_dataset(
    W, X_s, X_v, T, Y, A, *, test_units: Sequence[int], X_s_var: Sequence[str], X_v_var: Sequence[str],
    W_var: Sequence[str] = W_VARS, T_var: Sequence[str] = T_VARS, Y_var: Sequence[str] = Y_VARS,
    A_var: Sequence[str] = A_VARS, flights: dict | None = None, raw: dict | None = None, attrs: dict | None = None,
    units: dict | None = None,
) -> Dataset:
    """Build a `Dataset` from all rows, the rows of the aircraft in ``test_units`` forming the test split.

    **Arguments:** the six blocks as arrays with the same number of rows (``Y`` may be 1-D);
    ``test_units``: aircraft numbers (values of the ``unit`` column of ``A``); the column names;
    ``units``: per-column units where the naming rule (`unit_of`) does not give them.
    """
    A = np.asarray(A)
    rows = {b: np.shape(x)[0] for b, x in zip(BLOCKS, (W, X_s, X_v, T, Y, A))}
    if len(set(rows.values())) != 1:
        raise ValueError(f"blocks have different row counts: {rows}")
    mask = np.isin(A[:, list(A_var).index("unit")], np.asarray(test_units))
    blocks = [np.asarray(b) for b in (W, X_s, X_v, T, Y, A)]
    blocks[4] = blocks[4].reshape(blocks[4].shape[0], -1)

    def split(m):
        return Split(*(b[m] for b in blocks))

    ds = Dataset(
        dev=split(~mask), test=split(mask), W_var=tuple(W_var), X_s_var=tuple(X_s_var), X_v_var=tuple(X_v_var),
        T_var=tuple(T_var), Y_var=tuple(Y_var), A_var=tuple(A_var),
        flights={k: np.asarray(v) for k, v in (flights or {}).items()},
        raw={k: np.asarray(v) for k, v in (raw or {}).items()}, attrs=dict(attrs or {}),
        units={k: (v if isinstance(v, str) else tuple(v)) for k, v in (units or {}).items()},
    )
    _check(ds)
    return ds


def flight_table(summaries: dict[str, Any], *, test_units: Sequence[int] = (), first_unit: int = 1) -> dict[str, np.ndarray]:
    """Flatten per-flight figures of a campaign into the ``flights/`` table, one row per (aircraft, flight).

    **Arguments:** ``summaries``: name → array ``(n_aircraft, n_flights)`` (e.g. `usage_summary`
    vmapped over aircraft and scanned over flights); ``test_units``: aircraft numbers of the test
    split; ``first_unit``: number of the first aircraft.

    **Returns:** columns ``unit``, ``flight``, ``split`` (0 dev, 1 test) and every summary, each
    ``(n_aircraft · n_flights,)``, aircraft-major.
    """
    arrays = {k: np.asarray(v) for k, v in summaries.items()}
    shapes = {k: v.shape for k, v in arrays.items()}
    if not arrays or len(set(shapes.values())) != 1 or len(next(iter(shapes.values()))) != 2:
        raise ValueError(f"summaries must all have the same 2-D shape (n_aircraft, n_flights), got {shapes}")
    n_a, n_f = next(iter(shapes.values()))
    unit = np.repeat(np.arange(first_unit, first_unit + n_a), n_f)
    out = {"unit": unit, "flight": np.tile(np.arange(n_f), n_a),
           "split": np.isin(unit, np.asarray(test_units)).astype(np.int64)}
    clash = sorted(set(out) & set(arrays))
    if clash:
        raise ValueError(f"summary names {clash} are reserved flight-table columns")
    out.update({k: v.reshape(-1) for k, v in arrays.items()})
    return out


def write_dataset(path: str | os.PathLike, ds: Dataset, *, compression: str | None = "gzip") -> None:
    """Write a `Dataset` to an HDF5 file (module doc); replaces ``path`` atomically (`atomic_write`:
    a reader, or a run killed mid-write, finds the previous file or the new one, whole).

    **Raises:** `ValueError` for inconsistent shapes or names (see the schema), or an attribute that is
    not a ``str``, ``int``, ``float`` or ``bool`` (before anything is written).
    """
    _check(ds)
    for k, v in ds.attrs.items():
        if not isinstance(v, (str, int, float, bool, np.integer, np.floating)):
            raise ValueError(f"attribute {k!r} has type {type(v).__name__}, allowed: str, int, float, bool")
    atomic_write(path, lambda tmp: _write_hdf5(tmp, ds, compression))


def _write_hdf5(path: Path, ds: Dataset, compression: str | None) -> None:
    with h5py.File(path, "w") as f:
        for split in ("dev", "test"):
            s = getattr(ds, split)
            for block in BLOCKS:
                d = f.create_dataset(f"{block}_{split}", data=getattr(s, block), compression=compression)
                d.attrs["units"] = np.asarray(ds.units[block], dtype="S16").reshape(-1)
        for block in BLOCKS:
            names = getattr(ds, f"{block}_var")
            d = f.create_dataset(f"{block}_var", data=np.asarray(names, dtype=f"S{NAME_LEN}").reshape(len(names)))
            d.attrs["units"] = np.asarray(ds.units[block], dtype="S16").reshape(-1)
        g = f.create_group("flights")
        for k, v in ds.flights.items():
            d = g.create_dataset(k, data=np.asarray(v), compression=compression)
            d.attrs["units"] = ds.units[f"flights/{k}"]
        r = f.create_group("raw")
        for k, v in ds.raw.items():
            r.create_dataset(k, data=np.asarray(v), compression=compression)
        for k, v in ds.attrs.items():
            f.attrs[k] = v


def _units(d, n: int) -> tuple[str, ...] | None:
    u = d.attrs.get("units")
    if u is None:
        return None
    u = tuple(x.decode() if isinstance(x, bytes) else str(x) for x in np.atleast_1d(u))
    return u if len(u) == n else None


def read_dataset(path: str | os.PathLike, *, allow_nonfinite: bool = False) -> Dataset:
    """Read a file written by `write_dataset` back into a `Dataset` (same arrays, names, tables, units).

    **Raises:** `DatasetError` naming the file and the item: no such file, a directory, an empty
    file, not an HDF5 file, a block (``W_dev`` ... ``A_var``) missing or of a shape that does not
    match its names, and — unless ``allow_nonfinite`` — NaN or ±inf in a numeric block (the first
    offending row and column named).
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise DatasetError(f"{path}: no such dataset file")
    if os.path.isdir(path):
        raise DatasetError(f"{path}: is a directory, not a dataset file (HDF5)")
    if os.path.getsize(path) == 0:
        raise DatasetError(f"{path}: empty file, not a dataset (HDF5)")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise DatasetError(f"{path}: not a readable HDF5 file ({err})") from None
    with f:
        def get(name):
            if name not in f or not isinstance(f[name], h5py.Dataset):
                raise DatasetError(f"{path}: missing dataset {name!r} (an N-CMAPSS file has "
                                   + ", ".join(f"{b}_dev, {b}_test, {b}_var" for b in BLOCKS) + ")")
            return f[name]

        names = {b: _names_checked(path, get(f"{b}_var"), b) for b in BLOCKS}
        units = {}
        for b in BLOCKS:
            u = _units(get(f"{b}_var"), len(names[b]))
            if u is not None:
                units[b] = u
        splits = {}
        for split in ("dev", "test"):
            arrays = []
            for b in BLOCKS:
                a = np.array(get(f"{b}_{split}"))
                if a.ndim != 2 or a.shape[1] != len(names[b]):
                    raise DatasetError(f"{path}: {b}_{split} has shape {a.shape}, expected (n, {len(names[b])}) "
                                       f"for the {len(names[b])} names of {b}_var")
                if not allow_nonfinite and np.issubdtype(a.dtype, np.number):
                    bad = ~np.isfinite(a)
                    if bad.any():
                        r, c = np.argwhere(bad)[0]
                        raise DatasetError(
                            f"{path}: {b}_{split} has {int(bad.sum())} non-finite values (NaN or inf), the first at "
                            f"row {r}, column {names[b][c]!r} = {a[r, c]}; pass allow_nonfinite=True to read it anyway")
                arrays.append(a)
            rows = {b: a.shape[0] for b, a in zip(BLOCKS, arrays)}
            if len(set(rows.values())) != 1:
                raise DatasetError(f"{path}: blocks of split {split!r} have different row counts: {rows}")
            splits[split] = Split(*arrays)
        flights, raw = {}, {}
        if "flights" in f:
            for k, v in f["flights"].items():
                flights[k] = np.array(v)
                u = v.attrs.get("units")
                if u is not None:
                    units[f"flights/{k}"] = u.decode() if isinstance(u, bytes) else str(u)
        if "raw" in f:
            raw = {k: np.array(v) for k, v in f["raw"].items()}
        attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
    lengths = {k: v.shape[0] for k, v in flights.items() if v.ndim}
    if len(set(lengths.values())) > 1:
        raise DatasetError(f"{path}: flight-table columns have different lengths: {lengths}")
    return Dataset(dev=splits["dev"], test=splits["test"], flights=flights, raw=raw, attrs=attrs, units=units,
                   **{f"{b}_var": names[b] for b in BLOCKS})


def _names_checked(path, d, block) -> tuple[str, ...]:
    try:
        return tuple(str(x) for x in np.array(d).astype(f"U{NAME_LEN}").reshape(-1))
    except (TypeError, ValueError) as err:
        raise DatasetError(f"{path}: {block}_var is not an array of column names ({err})") from None


def datasets_equal(a: Dataset, b: Dataset) -> bool:
    """Exact equality of two datasets (arrays, names, tables, attributes)."""
    for f in dataclasses.fields(Dataset):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, Split):
            if not all(np.array_equal(getattr(x, blk), getattr(y, blk)) for blk in BLOCKS):
                return False
        elif f.name in ("flights", "raw"):
            if x.keys() != y.keys() or not all(np.array_equal(x[k], y[k]) for k in x):
                return False
        elif x != y:
            return False
    return True
