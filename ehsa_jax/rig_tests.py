"""Rig tests: their waveforms, the rig's limits, the hand-made set and test files (TOML).

A rig test drives the pair for ``duration`` seconds from rest: a closed-loop position command on
both ECUs, or an open-loop current on the active actuator's valve, with the surface free, on a
spring load or blocked. The command starts at `T_START`. Kinds (``offset`` is the level the
waveform runs about, ``τ = t − T_START``, ``D = duration − T_START``):

| kind | loop | waveform for τ ≥ 0 | unit of amplitude, offset |
|---|---|---|---|
| ``sine`` | closed | offset + a sin(2π f τ) | m |
| ``step`` | closed | offset + a | m |
| ``chirp`` | closed | offset + a sin(2π (f τ + (f_end − f) τ² / (2D))) | m |
| ``triangle`` | closed | offset + a tri(f τ) | m |
| ``current_sine`` | open | offset + a sin(2π f τ) | A |
| ``current_ramp`` | open | offset + a (2τ/D − 1) (−a before the start) | A |
| ``current_triangle`` | open | offset + a tri(f τ) | A |
| ``current_step`` | open | offset + a | A |

tri(u) = 1 − 4 |frac(u + ¼) − ½| is the unit triangle wave that starts at 0 rising. Before
`T_START` the command is 0 (the current of ``current_ramp`` −a).

**Limits** (`RigLimits`, checked by `check_test` when a test is built or read): position within
±``stroke`` (the shorter half stroke less a margin), command slope of continuous waveforms within
``rate``, currents within ±``current``, load force k_L |x| within ``force``, load stiffness at most
``k_load`` in closed loop; an open-loop test either blocks the surface (``k_load = K_BLOCKED``) or
leaves it free with a zero-mean current whose rod excursion, estimated with ``k_v`` (the largest
velocity gain of a unit in the tolerance bands), stays within ``stroke``; durations within
[``duration_min``, ``duration_max``] and a test set within ``budget`` seconds.

**Test files** (TOML, `save_tests` / `load_tests`): one ``[[test]]`` table per test with the
fields of `RigTest` (``loop = "closed" | "open"``, ``active = 0 | 1`` the index of the active
actuator); an optional ``[design]`` table records how a designed set was made.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import jax.numpy as jnp
import numpy as np

from . import io

T_START = 0.05  # s, the commands start after this (the pair settles at rest first)
RATED = 8.0e-3  # A, rated servo current (docs/model.md §0)
K_BLOCKED = 1.0e10  # N/m, load stiffness that blocks the surface (stall / blocked-port tests)
CLOSED_KINDS = ("sine", "step", "chirp", "triangle")
OPEN_KINDS = ("current_sine", "current_ramp", "current_triangle", "current_step")
KINDS = CLOSED_KINDS + OPEN_KINDS
PERIODIC = ("sine", "chirp", "triangle", "current_sine", "current_triangle")


class RigTestError(ValueError):
    """A rig test (or test file) is malformed or outside the rig's limits."""


@dataclass(frozen=True)
class RigLimits:
    """What the rig may do to a unit (module doc). Defaults: the nominal pair's rig."""

    stroke: float = 0.050  # m, |position| (shorter half stroke 59.9 mm less 10 mm)
    rate: float = 0.40  # m/s, command slope of sines, chirps and triangles
    current: float = RATED  # A, |open-loop current|
    force: float = 1.5e5  # N, |k_load x| in closed loop (stall load 180 kN, docs/model.md §2)
    k_load: float = 5.0e6  # N/m, closed-loop load stiffness (cruise hinge stiffness ≈ 1.3e6)
    k_v: float = 40.0  # (m/s)/A, velocity gain bound for the free-rod excursion (nominal ≈ 33, §1.9)
    duration_min: float = 0.15  # s
    duration_max: float = 1.0  # s
    budget: float = 4.8  # s, total test time (the hand-made set: 8 × 0.6 s)


LIMITS = RigLimits()


@dataclass(frozen=True)
class RigTest:
    """One rig test (module doc): a closed-loop command or an open-loop current on actuator ``active``.

    ``duration`` None means the length the rig is run with (``simulate_rig(duration_s=...)``).
    """

    name: str
    open_loop: bool
    active: int  # index of the active actuator (0: actuator 1, 1: actuator 2)
    kind: str
    amplitude: float  # m (closed loop) or A (open loop)
    freq: float = 2.0  # Hz (periodic kinds), start frequency (chirp)
    freq_end: float = 15.0  # Hz, chirp end frequency
    k_load: float = 0.0  # N/m
    offset: float = 0.0  # m or A
    duration: float | None = None  # s

    def length(self, default_s: float) -> float:
        """The test's duration [s], ``default_s`` when it has none of its own."""
        return float(self.duration) if self.duration is not None else float(default_s)


RIG_TESTS: tuple[RigTest, ...] = (
    RigTest("sine_small", False, 0, "sine", 2.0e-3),
    RigTest("sine_large", False, 0, "sine", 30.0e-3),
    RigTest("step_small", False, 0, "step", 1.0e-3),
    RigTest("step_large", False, 0, "step", 20.0e-3),
    RigTest("chirp", False, 0, "chirp", 1.0e-3, 1.0, 15.0),
    RigTest("standby_sine", False, 1, "sine", 10.0e-3),
    RigTest("flow_gain", True, 0, "current_sine", 0.5 * RATED, 1.5),
    RigTest("pressure_gain", True, 0, "current_ramp", 0.05 * RATED, k_load=K_BLOCKED),
)
TEST_NAMES: tuple[str, ...] = tuple(t.name for t in RIG_TESTS)


def designed_path() -> Path:
    """The shipped designed test set, ``configs/rig_design.toml`` (docs/model.md §4)."""
    from .config import CONFIG_DIR

    return CONFIG_DIR / "rig_design.toml"


def triangle(u):
    """Unit triangle wave of phase ``u`` [cycles]: 0 at u = 0, rising, peaks ±1 at u = ¼, ¾."""
    return 1.0 - 4.0 * jnp.abs(jnp.mod(u + 0.25, 1.0) - 0.5)


def waveform(kind: str, t, amplitude, freq, freq_end, offset, duration):
    r"""The command (closed loop, [m]) or current (open loop, [A]) of a test at times ``t`` [s].

    Traceable and differentiable in every numeric argument (the design optimises them);
    ``kind`` is static. Module doc for the waveforms.
    """
    on = t >= T_START
    tau = jnp.maximum(t - T_START, 0.0)
    span = jnp.maximum(duration - T_START, 1e-9)
    if kind in ("sine", "current_sine"):
        w = offset + amplitude * jnp.sin(2.0 * jnp.pi * freq * tau)
    elif kind in ("step", "current_step"):
        w = offset + amplitude + 0.0 * tau
    elif kind == "chirp":
        w = offset + amplitude * jnp.sin(2.0 * jnp.pi * (freq * tau + 0.5 * (freq_end - freq) / span * tau**2))
    elif kind in ("triangle", "current_triangle"):
        w = offset + amplitude * triangle(freq * tau)
    elif kind == "current_ramp":
        return jnp.where(on, offset + amplitude * (2.0 * tau / span - 1.0), offset - amplitude)
    else:
        raise RigTestError(f"unknown rig test kind {kind!r}; allowed: {list(KINDS)}")
    return jnp.where(on, w, 0.0)


def test_signals(test: RigTest, n_ticks: int, rate_hz: float, duration_s: float | None = None):
    """``(x_cmd (T,), current (T, 2))`` of a rig test, as numpy float64 arrays [m], [A].

    ``duration_s``: the test's length for the chirp and ramp laws (default: its own, else the
    ``n_ticks`` recorded).
    """
    t = np.arange(n_ticks) / rate_hz
    dur = test.length(duration_s if duration_s is not None else n_ticks / rate_hz)
    w = np.asarray(waveform(test.kind, t, test.amplitude, test.freq, test.freq_end, test.offset, dur), np.float64)
    x = np.zeros(n_ticks)
    cur = np.zeros((n_ticks, 2))
    if test.kind in OPEN_KINDS:
        cur[:, test.active] = w
    else:
        x = w
    return x, cur


def _fail(test: RigTest, field: str, value, allowed: str):
    raise RigTestError(f"rig test {test.name!r}: {field} = {value!r} {allowed}")


def peak(test: RigTest) -> float:
    """Largest |command| or |current| of a test [m or A]."""
    lo_hi = (abs(test.offset - test.amplitude), abs(test.offset + test.amplitude))
    return abs(test.offset + test.amplitude) if test.kind in ("step", "current_step") else max(lo_hi)


def slope(test: RigTest) -> float:
    """Largest command slope of a continuous closed-loop waveform [m/s] (0 for steps)."""
    a = abs(test.amplitude)
    if test.kind == "sine":
        return 2.0 * math.pi * test.freq * a
    if test.kind == "chirp":
        return 2.0 * math.pi * max(test.freq, test.freq_end) * a
    if test.kind == "triangle":
        return 4.0 * test.freq * a
    return 0.0


def excursion(test: RigTest, k_v: float) -> float:
    """Rod excursion of a free open-loop test at velocity gain ``k_v`` [m] (module doc)."""
    a = abs(test.amplitude)
    if test.kind == "current_sine":
        return k_v * a / (math.pi * test.freq)
    if test.kind == "current_triangle":
        return k_v * a / (4.0 * test.freq)
    return math.inf


def check_test(test: RigTest, limits: RigLimits = LIMITS) -> RigTest:
    """Check a test's fields and the rig's limits (module doc); returns it.

    **Raises:** `RigTestError` naming the test, the field and the allowed range.
    """
    if not test.name or not all(c.isalnum() or c in "_-" for c in test.name):
        _fail(test, "name", test.name, "must be a non-empty word of letters, digits, _ and -")
    if test.kind not in KINDS:
        _fail(test, "kind", test.kind, f"is not one of {list(KINDS)}")
    if test.open_loop != (test.kind in OPEN_KINDS):
        loop = "open" if test.kind in OPEN_KINDS else "closed"
        _fail(test, "loop", "open" if test.open_loop else "closed", f"must be {loop!r} for kind {test.kind!r}")
    if test.active not in (0, 1):
        _fail(test, "active", test.active, "must be 0 (actuator 1) or 1 (actuator 2)")
    for f in ("amplitude", "freq", "freq_end", "k_load", "offset"):
        if not math.isfinite(getattr(test, f)):
            _fail(test, f, getattr(test, f), "must be finite")
    if test.kind in PERIODIC and not (0.1 <= test.freq <= 100.0):
        _fail(test, "freq", test.freq, "is out of range [0.1, 100] Hz")
    if test.kind == "chirp" and not (0.1 <= test.freq_end <= 100.0):
        _fail(test, "freq_end", test.freq_end, "is out of range [0.1, 100] Hz")
    if test.duration is not None and not (limits.duration_min <= test.duration <= limits.duration_max):
        _fail(test, "duration", test.duration, f"is out of range [{limits.duration_min:g}, {limits.duration_max:g}] s")
    if not test.open_loop:
        if peak(test) > limits.stroke * (1 + 1e-9):
            _fail(test, "|offset| + |amplitude|", peak(test), f"exceeds the stroke limit {limits.stroke:g} m")
        if slope(test) > limits.rate * (1 + 1e-9):
            _fail(test, "command slope", round(slope(test), 6), f"exceeds the rate limit {limits.rate:g} m/s")
        if not (0.0 <= test.k_load <= limits.k_load):
            _fail(test, "k_load", test.k_load, f"is out of range [0, {limits.k_load:g}] N/m in closed loop")
        if test.k_load * peak(test) > limits.force * (1 + 1e-9):
            _fail(test, "k_load x peak", test.k_load * peak(test), f"exceeds the load force limit {limits.force:g} N")
        return test
    if peak(test) > limits.current * (1 + 1e-9):
        _fail(test, "|offset| + |amplitude|", peak(test), f"exceeds the current limit {limits.current:g} A")
    if test.k_load == K_BLOCKED:
        return test
    if test.k_load != 0.0:
        _fail(test, "k_load", test.k_load, f"must be 0 (surface free) or {K_BLOCKED:g} (blocked) in open loop")
    if test.kind not in ("current_sine", "current_triangle") or test.offset != 0.0:
        _fail(test, "kind/offset", f"{test.kind}/{test.offset:g}",
              "with the surface free needs a zero-mean current (current_sine or current_triangle, offset 0)")
    if excursion(test, limits.k_v) > limits.stroke * (1 + 1e-9):
        _fail(test, "rod excursion", round(excursion(test, limits.k_v), 6),
              f"exceeds the stroke limit {limits.stroke:g} m (raise freq or lower amplitude)")
    return test


def check_set(tests: Sequence[RigTest], default_s: float, limits: RigLimits = LIMITS) -> float:
    """Check every test and the set's total time against ``limits.budget``; returns the total [s]."""
    names = [t.name for t in tests]
    if not tests:
        raise RigTestError("a rig test set needs at least one test")
    if len(set(names)) != len(names):
        raise RigTestError(f"duplicate rig test names in {names}")
    for t in tests:
        check_test(t, limits)
    total = sum(t.length(default_s) for t in tests)
    if total > limits.budget * (1 + 1e-9):
        raise RigTestError(f"rig tests take {total:g} s in all, above the test-time budget {limits.budget:g} s")
    return total


_FIELDS = ("kind", "loop", "active", "amplitude", "freq", "freq_end", "offset", "k_load", "duration")


def test_table(t: RigTest) -> dict[str, Any]:
    """A test as the fields of its TOML table."""
    d = dict(name=t.name, kind=t.kind, loop="open" if t.open_loop else "closed", active=t.active,
             amplitude=t.amplitude, freq=t.freq, freq_end=t.freq_end, offset=t.offset, k_load=t.k_load)
    if t.duration is not None:
        d["duration"] = t.duration
    return d


def from_table(d: dict[str, Any], where: str) -> RigTest:
    """A `RigTest` from its TOML table. **Raises:** `RigTestError` naming ``where`` and the field."""
    unknown = sorted(set(d) - {"name", *_FIELDS})
    if unknown:
        raise RigTestError(f"{where}: unknown field(s) {unknown}; allowed: {['name', *_FIELDS]}")
    for f in ("name", "kind", "amplitude"):
        if f not in d:
            raise RigTestError(f"{where}: missing field {f!r}")
    if not isinstance(d["name"], str) or d["kind"] not in KINDS:
        raise RigTestError(f"{where}: name must be a string and kind one of {list(KINDS)}, got "
                           f"{d['name']!r}, {d['kind']!r}")
    loop = d.get("loop", "open" if d["kind"] in OPEN_KINDS else "closed")
    if loop not in ("open", "closed"):
        raise RigTestError(f"{where}: loop = {loop!r} must be 'open' or 'closed'")
    active = d.get("active", 0)
    if isinstance(active, bool) or not isinstance(active, int):
        raise RigTestError(f"{where}: active = {active!r} must be 0 or 1")
    num = {}
    for f in ("amplitude", "freq", "freq_end", "offset", "k_load", "duration"):
        if f in d:
            v = d[f]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise RigTestError(f"{where}: {f} = {v!r} must be a number")
            num[f] = float(v)
    return RigTest(d["name"], loop == "open", active, d["kind"], **num)


def tests_text(tests: Sequence[RigTest], header: str = "", design: dict[str, Any] | None = None) -> str:
    """A test set as TOML text (module doc)."""

    def fmt(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return repr(float(v)) if isinstance(v, float) else repr(v)
        return json.dumps(v)

    lines = [f"# {h}".rstrip() for h in header.splitlines()] if header else []
    if design:
        lines.append("\n[design]")
        for k, v in design.items():
            lines.append(f"{k} = " + ("[" + ", ".join(fmt(x) for x in v) + "]" if isinstance(v, list) else fmt(v)))
    for t in tests:
        lines.append("\n[[test]]")
        lines += [f"{k} = {fmt(v)}" for k, v in test_table(t).items()]
    return "\n".join(lines).lstrip("\n") + "\n"


def save_tests(path: str | Path, tests: Sequence[RigTest], header: str = "", design: dict[str, Any] | None = None):
    """Write a test file (TOML), atomically (`ehsa_jax.io.atomic_write_text`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    io.atomic_write_text(path, tests_text(tests, header, design))
    return path


def load_tests(path: str | Path, limits: RigLimits = LIMITS, default_s: float = 0.6) -> tuple[RigTest, ...]:
    """Read and check a test file: every test (`check_test`) and the set's budget (`check_set`).

    **Raises:** `RigTestError` naming the file, the test and the field.
    """
    path = Path(path)
    text = io.read_text(path, "rig test file (TOML)", RigTestError)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise RigTestError(f"{path}: not valid TOML ({err})") from None
    unknown = sorted(set(doc) - {"test", "design"})
    if unknown:
        raise RigTestError(f"{path}: unknown table(s) {unknown}; a test file has [[test]] tables and [design]")
    rows = doc.get("test")
    if not isinstance(rows, list) or not rows:
        raise RigTestError(f"{path}: no [[test]] tables")
    try:
        tests = tuple(from_table(d, f"{path}: test {k + 1}") for k, d in enumerate(rows))
        check_set(tests, default_s, limits)
    except RigTestError as err:
        raise RigTestError(f"{path}: {err}" if str(path) not in str(err) else str(err)) from None
    return tests


def replace(test: RigTest, **changes) -> RigTest:
    """``test`` with fields changed."""
    return dataclasses.replace(test, **changes)
