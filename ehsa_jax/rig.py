"""Virtual test rig: a hidden "unit under test", its rig tests, the rig file and its loader.

A unit under test is the nominal pair whose actuator 1 (and the rig's oil) have the parameters
`DEFAULT_PARAMS` drawn from their production tolerance bands (`draw_unit`, `tolerance`). Those values are the
ground truth: `generate` writes them to a separate JSON file, never into the rig file that the
calibrator reads.

**Rig tests** (`ehsa_jax.rig_tests`: kinds, waveforms, the rig's limits, test files). The
hand-made set `RIG_TESTS` (docs/model.md §4), all of the rig's ``duration``:

| name | loop | what | mainly informs |
|---|---|---|---|
| ``sine_small`` | closed | 2 Hz sine, 2 mm | loop gain (C_d, k_w, M0), lag |
| ``sine_large`` | closed | 2 Hz sine, 30 mm (rate-limited) | flow gain at large spool opening, seal friction |
| ``step_small`` | closed | 1 mm step | time constant, null bias (integrator current) |
| ``step_large`` | closed | 20 mm step | rate limit, surface mode (bulk modulus) |
| ``chirp`` | closed | 1 mm, 1 → 15 Hz linear sweep | frequency response, surface mode |
| ``standby_sine`` | closed | actuator 2 active, actuator 1 in standby, 10 mm 2 Hz | standby damping c_d of actuator 1 |
| ``flow_gain`` | open | current sine ±4 mA at 1.5 Hz, rod free | spool LVT vs current (flow-gain proxy), Q/i |
| ``pressure_gain`` | open | current ramp ±5 % rated, surface blocked | blocked Δp vs current (pressure gain), null bias, clearance, leakage |

A designed set (`ehsa_jax.calibration.design`, ``ehsa-jax rig --design``) is a test file whose
tests carry their own durations.

The rig records what a rig can measure: the sampled, noisy, quantized signals of both actuators
``lvdt`` [m], ``spool_lvt`` [m], ``dp`` [Pa] and ``coil_current`` of the active lane [A], each
``(n_tests, T, 2)``, plus optional outliers (spikes). The generator runs with ``solver="rk4"``
by default, and with the converters and the noise inside the loop; the calibrator models both
(`ehsa_jax.calibration.likelihood`) but integrates with Heun, so the fit is not a self-fit.

**Rig file** (``.npz``, `save_rig` / `load_rig`): arrays ``lvdt``, ``spool_lvt``, ``dp``,
``coil_current`` ``(n_tests, T, 2)`` float; ``x_cmd`` ``(n_tests, T)`` [m]; ``current``
``(n_tests, T, 2)`` [A] (open-loop tests; zeros otherwise); ``open_loop`` ``(n_tests,)`` bool;
``active`` ``(n_tests,)`` int (0 or 1); ``k_load`` ``(n_tests,)`` [N/m]; ``length``
``(n_tests,)`` int, the ticks recorded by each test (T is the longest; every array holds zeros
past a test's length; absent: every test has T); ``meta`` a JSON string (``format``, ``tests``, ``rate_hz``, ``sigma`` per
channel, ``config``, ``unit``, ``test_defs`` the test definitions, generation settings). Format
``ehsa_jax.rig/2``; files of format ``ehsa_jax.rig/1`` (no ``length``: every test of length T)
are read too. The truth is ``<stem>.truth.json``: ``{"params": {name: value}, ...}``.
`load_rig` checks every key, dtype, shape and value and raises `RigFileError` naming the
offending entry.
"""

from __future__ import annotations

import functools
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from . import io
from . import params as P
from . import paths as PP
from . import tolerances as TL
from .config import nominal
from .inputs import PairInputs, constant_inputs
from .rig_tests import K_BLOCKED as K_BLOCKED
from .rig_tests import LIMITS as LIMITS
from .rig_tests import RATED as RATED
from .rig_tests import RIG_TESTS as RIG_TESTS
from .rig_tests import T_START as T_START
from .rig_tests import TEST_NAMES as TEST_NAMES
from .rig_tests import RigLimits as RigLimits
from .rig_tests import RigTest as RigTest
from .rig_tests import RigTestError as RigTestError
from .rig_tests import check_set, test_table
from .rig_tests import designed_path as designed_path
from .rig_tests import load_tests as load_tests
from .rig_tests import test_signals as test_signals
from .simulate import DT, simulate_batch

FORMAT = "ehsa_jax.rig/2"
FORMATS = ("ehsa_jax.rig/1", FORMAT)  # formats load_rig reads
CHANNELS: tuple[str, ...] = ("lvdt", "spool_lvt", "dp", "coil_current")


class RigFileError(ValueError):
    """A rig file is missing, unreadable, or has a missing, malformed or inconsistent entry."""


# ------------------------------------------------------------------------------------------
# Parameters of the unit under test, named by `ehsa_jax.paths`: the unit under test is actuator 1,
# so its parameters are "actuator[0].<subsystem>.<field>" (and shared ones, "fluid.bulk_liquid").
# Their bands are the production tolerance table (`ehsa_jax.tolerances`, configs/tolerances.toml)
# that the fleet sampler draws from too.

DEFAULT_PARAMS: tuple[str, ...] = (
    "actuator[0].metering.clearance",
    "actuator[0].metering.cd",
    "actuator[0].first_stage.k_w",
    "actuator[0].torque_motor.mmf_magnet",
    "actuator[0].first_stage.x_j0",
    "actuator[0].seals.f_hydro",
    "actuator[0].spool.f_coulomb",
    "fluid.bulk_liquid",
    "actuator[0].hydraulics.leak_internal",
    "actuator[0].mode_valve.c_damp",
)
FALLBACK_REL = 0.10  # band of a parameter the table has none for: nominal ± 10 %


@functools.cache
def _nominal64() -> P.PairParams:
    return nominal(jnp.float64 if jax.config.jax_enable_x64 else None)


@functools.cache
def _bands():
    return TL.load_tolerances(nominal=_nominal64())


def tolerance(name: str) -> tuple[float, float, str]:
    """The band ``(lo, hi, scale)`` of a scalar parameter of the unit under test (``scale``: "log" or "linear").

    The band of ``name``'s field in the tolerance table, at the nominal pair's value. A
    parameter without an entry gets ±`FALLBACK_REL` of its nominal value (log scale for
    positive values), clipped to the field's range; a zero nominal gets the lowest 10 % of
    the range. **Raises:** `ValueError` for an unknown or non-scalar path (`ehsa_jax.paths`).
    """
    ref = PP.resolve_scalar(name)
    nom = PP.get(_nominal64(), ref)
    band = TL.band_for(_bands(), ref)
    if band is not None:
        lo, hi = band.limits(nom)
        return float(lo), float(hi), "log" if band.distribution == "log-uniform" else "linear"
    nom = float(nom)
    lo, hi = ref.range
    if nom > 0:
        return max(lo, (1 - FALLBACK_REL) * nom), min(hi, (1 + FALLBACK_REL) * nom), "log"
    if nom < 0:
        return max(lo, (1 + FALLBACK_REL) * nom), min(hi, (1 - FALLBACK_REL) * nom), "linear"
    return lo, lo + 0.1 * (hi - lo), "linear"


def draw_unit(key, names: Sequence[str] = DEFAULT_PARAMS) -> dict[str, float]:
    """Draw a unit under test: each parameter uniformly in its band (log-uniform on a "log" scale)."""
    u = np.asarray(jr.uniform(key, (len(names),), dtype=jnp.float64 if jax.config.jax_enable_x64 else None))
    out = {}
    for k, n in enumerate(names):
        lo, hi, scale = tolerance(n)
        out[n] = float(math.exp(math.log(lo) + u[k] * (math.log(hi) - math.log(lo)))) if scale == "log" \
            else float(lo + u[k] * (hi - lo))
    return out


def apply_values(params: P.PairParams, values: dict[str, float]) -> P.PairParams:
    """``params`` with the named scalar parameters set, each checked against its field's range
    (`ehsa_jax.paths.check_value`); ``controller.k_p`` is not re-derived (the ECU keeps its gain)."""
    for n, v in values.items():
        PP.check_value(PP.resolve_scalar(n), v)
    return PP.set_values(params, list(values), jnp.asarray([values[n] for n in values], params.dtype))


# ------------------------------------------------------------------------------------------
# Rig tests: `ehsa_jax.rig_tests` (kinds, waveforms, limits, the hand-made set, test files).


@dataclass(frozen=True)
class RigData:
    """A rig dataset in memory (the content of a rig file).

    - ``signals``: dict channel -> ``(n_tests, T, 2)`` measured signals (both actuators).
    - ``x_cmd`` ``(n_tests, T)`` [m], ``current`` ``(n_tests, T, 2)`` [A], ``open_loop`` ``(n_tests,)``,
      ``active`` ``(n_tests,)``, ``k_load`` ``(n_tests,)`` [N/m]: the test definitions.
    - ``meta``: dict (``tests``, ``rate_hz``, ``sigma`` per channel, ``config``, ``unit``, ...).
    - ``length``: ``(n_tests,)`` ticks recorded by each test, or None when every test has all T.
    """

    signals: dict[str, np.ndarray]
    x_cmd: np.ndarray
    current: np.ndarray
    open_loop: np.ndarray
    active: np.ndarray
    k_load: np.ndarray
    meta: dict[str, Any]
    length: np.ndarray | None = None

    @property
    def n_tests(self) -> int:
        return self.x_cmd.shape[0]

    @property
    def n_ticks(self) -> int:
        return self.x_cmd.shape[1]

    @property
    def lengths(self) -> np.ndarray:
        """Ticks recorded by each test, ``(n_tests,)`` int."""
        if self.length is None:
            return np.full(self.n_tests, self.n_ticks, np.int64)
        return np.asarray(self.length, np.int64)

    @property
    def mask(self) -> np.ndarray:
        """``(n_tests, T)`` bool: the recorded ticks of each test."""
        return np.arange(self.n_ticks)[None, :] < self.lengths[:, None]

    @property
    def tests(self) -> list[str]:
        return list(self.meta["tests"])

    def subset(self, tests: Sequence[str]) -> "RigData":
        """The rig data restricted to the named tests (in that order)."""
        idx = []
        for n in tests:
            if n not in self.tests:
                raise ValueError(f"unknown rig test {n!r}; this file has {self.tests}")
            idx.append(self.tests.index(n))
        idx = np.asarray(idx)
        meta = {**self.meta, "tests": [self.tests[i] for i in idx]}
        if "test_defs" in meta:
            meta["test_defs"] = [self.meta["test_defs"][i] for i in idx]
        return RigData({k: v[idx] for k, v in self.signals.items()}, self.x_cmd[idx], self.current[idx],
                       self.open_loop[idx], self.active[idx], self.k_load[idx], meta,
                       None if self.length is None else self.lengths[idx])

    def truncate(self, n_ticks: int) -> "RigData":
        """The first ``n_ticks`` ticks of every test."""
        return RigData({k: v[:, :n_ticks] for k, v in self.signals.items()}, self.x_cmd[:, :n_ticks],
                       self.current[:, :n_ticks], self.open_loop, self.active, self.k_load, dict(self.meta),
                       None if self.length is None else np.minimum(self.lengths, n_ticks))


def sensor_sigma(params: P.PairParams) -> dict[str, float]:
    r"""Standard deviation of each channel's measurement error: noise ⊕ quantization, \sqrt{σ² + q²/12}."""
    se = params.sensors

    def q(rng, bits):
        return 2.0 * float(rng) / 2.0 ** float(bits)

    return {
        "lvdt": math.hypot(float(se.lvdt_noise), q(se.lvdt_range, se.lvdt_bits) / math.sqrt(12)),
        "spool_lvt": math.hypot(float(se.lvt_noise), q(se.lvt_range, se.lvt_bits) / math.sqrt(12)),
        "dp": math.hypot(float(se.dp_noise), q(se.dp_range, se.dp_bits) / math.sqrt(12)),
        "coil_current": math.hypot(float(se.current_noise), q(se.current_range, se.current_bits) / math.sqrt(12)),
    }


def test_inputs(params: P.PairParams, x_cmd, active, k_load) -> PairInputs:
    """Batched `PairInputs` ``(n_tests, T)`` of a set of rig tests."""
    inputs = [constant_inputs(jnp.asarray(x_cmd[k], params.dtype), k_load=float(k_load[k]), active=int(active[k]))
              for k in range(len(active))]
    return jax.tree.map(lambda *a: jnp.stack(a), *inputs)


def simulate_rig(params: P.PairParams, key, *, duration_s: float = 0.6, tests: Sequence[RigTest] = RIG_TESTS,
                 solver: str = "rk4", dt: float = DT, outlier_rate: float = 5e-4,
                 outlier_sigma: float = 20.0, config: str = "configs/nominal.toml", unit: str = "") -> RigData:
    """Run the rig tests on a pair with the full simulator (noise, ADC/DAC, ``solver``) and record.

    Closed- and open-loop tests run as one `simulate_batch` call (``open_loop`` mask), each for
    its own duration (``duration_s`` for tests without one); the batch runs for the longest and
    every array is zero past a test's length. Outliers: each sample is replaced, with probability
    ``outlier_rate``, by itself plus ``outlier_sigma`` channel sigmas of random sign (spikes, the
    robust loss is there for them).
    """
    rate = float(params.controller.rate_hz)
    lengths = np.array([round(t.length(duration_s) * rate) for t in tests], np.int64)
    n = int(lengths.max())
    defs = [test_signals(t, n, rate, t.length(duration_s)) for t in tests]
    x_cmd = np.stack([d[0] for d in defs])
    current = np.stack([d[1] for d in defs])
    open_loop = np.array([t.open_loop for t in tests])
    active = np.array([t.active for t in tests], dtype=np.int64)
    k_load = np.array([t.k_load for t in tests])
    k_sim, k_out = jr.split(key)
    keys = jr.split(k_sim, len(tests))
    inputs = test_inputs(params, x_cmd, active, k_load)
    res = simulate_batch(params, inputs, keys, current=jnp.asarray(current, params.dtype), open_loop=open_loop,
                         solver=solver, dt=dt, record=CHANNELS)
    # Coil current: lane 1, the active lane of both actuators.
    out = {c: np.asarray(res.signals[c][..., 0] if c == "coil_current" else res.signals[c]) for c in CHANNELS}
    sigma = sensor_sigma(params)
    if outlier_rate > 0:
        ko = jr.split(k_out, len(CHANNELS))
        for k, c in enumerate(CHANNELS):
            hit, sign = jr.split(ko[k])
            m = np.asarray(jr.uniform(hit, out[c].shape)) < outlier_rate
            s = np.where(np.asarray(jr.bernoulli(sign, 0.5, out[c].shape)), 1.0, -1.0)
            out[c] = np.where(m, out[c] + outlier_sigma * sigma[c] * s, out[c])
    valid = np.arange(n)[None, :] < lengths[:, None]
    out = {c: np.where(valid[:, :, None], v, 0.0) for c, v in out.items()}
    x_cmd = np.where(valid, x_cmd, 0.0)
    current = np.where(valid[:, :, None], current, 0.0)
    meta = dict(format=FORMAT, tests=[t.name for t in tests], rate_hz=rate, duration_s=duration_s,
                sigma=sigma, config=str(config), unit=unit, solver=solver, dt=dt, outlier_rate=outlier_rate,
                channels=list(CHANNELS), test_defs=[test_table(t) for t in tests])
    return RigData(out, x_cmd, current, open_loop, active, k_load, meta, lengths)


def generate(key, out_path: str | Path, *, names: Sequence[str] = DEFAULT_PARAMS, base: P.PairParams | None = None,
             extra: dict[str, float] | None = None, **kw) -> tuple[RigData, dict[str, float]]:
    """Draw a unit under test, run the rig and write ``out_path`` (``.npz``) and its truth JSON.

    **Arguments:**
    - ``key``: PRNG key (unit draw, sensor noise, outliers).
    - ``names``: the parameters drawn from their tolerance bands (the calibrator does not see them).
    - ``base``: the pair the unit departs from (default the nominal pair, float64).
    - ``extra``: values set on the unit besides the drawn ones (effects the calibrator does not
      fit, e.g. ``{"actuator[0].spool.b_v": 0.3}``); stored in the truth file.
    - ``kw``: passed to `simulate_rig` (``duration_s``, ``tests``, ``solver``, ``outlier_rate`` ...);
      ``limits`` (a `RigLimits`) the tests are checked against first (`ehsa_jax.rig_tests.check_set`).

    **Returns:** ``(rig_data, truth)``; files ``out_path`` and ``<stem>.truth.json``.
    """
    k_unit, k_rig = jr.split(key)
    base = base if base is not None else nominal(jnp.float64)
    check_set(tuple(kw.get("tests", RIG_TESTS)), kw.get("duration_s", 0.6), kw.pop("limits", LIMITS))
    truth = draw_unit(k_unit, names)
    unit = apply_values(base, {**truth, **(extra or {})})
    out_path = Path(out_path)
    data = simulate_rig(unit, k_rig, unit=out_path.stem, **kw)
    save_rig(out_path, data)
    io.atomic_write_text(truth_path(out_path), json.dumps(
        dict(params=truth, extra=extra or {}, solver=data.meta["solver"], rig_file=out_path.name), indent=2))
    return data, truth


def truth_path(rig_path: str | Path) -> Path:
    """The ground-truth JSON beside a rig file: ``<stem>.truth.json``."""
    p = Path(rig_path)
    return p.with_name(p.stem + ".truth.json")


def save_rig(path: str | Path, data: RigData) -> None:
    """Write a rig file (``.npz``, schema in the module docstring), atomically (`ehsa_jax.io.atomic_write`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, **{c: np.asarray(data.signals[c], np.float64) for c in CHANNELS},
                     x_cmd=np.asarray(data.x_cmd, np.float64), current=np.asarray(data.current, np.float64),
                     open_loop=np.asarray(data.open_loop, bool), active=np.asarray(data.active, np.int64),
                     k_load=np.asarray(data.k_load, np.float64), length=data.lengths,
                     meta=np.asarray(json.dumps({**data.meta, "format": FORMAT})))

    io.atomic_write(path, write)


def load_rig(path: str | Path) -> RigData:
    """Read and validate a rig file.

    **Raises:** `RigFileError` naming the file and what is wrong (missing file, not an npz,
    missing key, wrong format tag, wrong shape or dtype, non-finite value, inconsistent meta).
    """
    path = Path(path)
    if path.is_dir():
        raise RigFileError(f"{path}: is a directory, not a rig file (.npz)")
    if not path.is_file():
        raise RigFileError(f"rig file not found: {path}")
    if not zipfile.is_zipfile(path):
        # np.load would take any other bytes for a pickle and say so, which misleads.
        raise RigFileError(f"{path}: not an npz rig file (an .npz archive written by ehsa-jax rig)")
    try:
        z = np.load(path, allow_pickle=False)
        arrays = {k: z[k] for k in z.files}
    except Exception as err:  # noqa: BLE001 - any read failure is a bad file
        raise RigFileError(f"{path}: not a readable .npz rig file ({type(err).__name__}: {err})") from None

    def fail(msg):
        raise RigFileError(f"{path}: {msg}")

    required = (*CHANNELS, "x_cmd", "current", "open_loop", "active", "k_load", "meta")
    missing = [k for k in required if k not in arrays]
    if missing:
        fail(f"missing array(s) {missing}; a rig file holds {list(required)}")
    try:
        meta = json.loads(str(arrays["meta"]))
    except (json.JSONDecodeError, TypeError) as err:
        fail(f"'meta' is not a JSON string ({err})")
    if not isinstance(meta, dict):
        fail("'meta' must be a JSON object")
    if meta.get("format") not in FORMATS:
        fail(f"meta.format = {meta.get('format')!r}, expected one of {list(FORMATS)}")
    for k in ("tests", "rate_hz", "sigma"):
        if k not in meta:
            fail(f"meta has no {k!r}")
    x_cmd = arrays["x_cmd"]
    if x_cmd.ndim != 2 or not np.issubdtype(x_cmd.dtype, np.floating):
        fail(f"'x_cmd' must be a float array (n_tests, T), got {x_cmd.dtype} {x_cmd.shape}")
    n_tests, n_ticks = x_cmd.shape
    if n_tests < 1 or n_ticks < 10:
        fail(f"'x_cmd' has shape {x_cmd.shape}: need at least 1 test of 10 ticks")
    shapes = {**{c: (n_tests, n_ticks, 2) for c in CHANNELS}, "current": (n_tests, n_ticks, 2),
              "open_loop": (n_tests,), "active": (n_tests,), "k_load": (n_tests,)}
    for k, shp in shapes.items():
        if arrays[k].shape != shp:
            fail(f"{k!r} has shape {arrays[k].shape}, expected {shp} (from x_cmd {x_cmd.shape})")
    for k in (*CHANNELS, "x_cmd", "current", "k_load"):
        if not np.issubdtype(arrays[k].dtype, np.floating):
            fail(f"{k!r} must be floating point, got {arrays[k].dtype}")
        bad = ~np.isfinite(arrays[k])
        if bad.any():
            fail(f"{k!r} has {int(bad.sum())} non-finite value(s), first at index {tuple(int(i) for i in np.argwhere(bad)[0])}")
    if arrays["open_loop"].dtype != bool:
        fail(f"'open_loop' must be bool, got {arrays['open_loop'].dtype}")
    if not np.issubdtype(arrays["active"].dtype, np.integer) or not np.isin(arrays["active"], (0, 1)).all():
        fail(f"'active' must hold actuator indices 0 or 1, got {arrays['active'].tolist()}")
    if (arrays["k_load"] < 0).any():
        fail("'k_load' must be >= 0")
    tests = meta["tests"]
    if not isinstance(tests, list) or len(tests) != n_tests or not all(isinstance(t, str) for t in tests):
        fail(f"meta.tests must list {n_tests} test names, got {tests!r}")
    if len(set(tests)) != len(tests):
        fail(f"meta.tests has duplicate names {tests}")
    sigma = meta["sigma"]
    if not isinstance(sigma, dict) or set(sigma) != set(CHANNELS):
        fail(f"meta.sigma must give a standard deviation for each of {list(CHANNELS)}, got {sigma!r}")
    for c, s in sigma.items():
        if not (isinstance(s, (int, float)) and math.isfinite(s) and s > 0):
            fail(f"meta.sigma.{c} = {s!r} must be a positive number")
    rate = meta["rate_hz"]
    if not (isinstance(rate, (int, float)) and rate > 0):
        fail(f"meta.rate_hz = {rate!r} must be a positive number")
    length = None
    if "length" in arrays:
        length = arrays["length"]
        if length.shape != (n_tests,) or not np.issubdtype(length.dtype, np.integer):
            fail(f"'length' must be an int array ({n_tests},), got {length.dtype} {length.shape}")
        if (length < 10).any() or (length > n_ticks).any():
            fail(f"'length' = {length.tolist()} must lie in [10, {n_ticks}] ticks")
        length = length.astype(np.int64)
    signals = {c: arrays[c].astype(np.float64) for c in CHANNELS}
    return RigData(signals, x_cmd.astype(np.float64), arrays["current"].astype(np.float64), arrays["open_loop"],
                   arrays["active"].astype(np.int64), arrays["k_load"].astype(np.float64), meta, length)


def load_truth(rig_path: str | Path) -> dict[str, float] | None:
    """The ground-truth parameter values beside a rig file, or None if there is no truth file.

    **Raises:** `RigFileError` naming the truth file when it is a directory, not UTF-8 JSON, empty,
    or has no ``params`` object of numbers.
    """
    p = truth_path(rig_path)
    if not p.exists():
        return None
    doc = io.read_json(p, "truth JSON file", RigFileError)
    params = doc.get("params") if isinstance(doc, dict) else None
    if not isinstance(params, dict) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in params.values()):
        raise RigFileError(f"{p}: expected an object with a 'params' object of numbers, as ehsa-jax rig writes")
    return {k: float(v) for k, v in params.items()}
