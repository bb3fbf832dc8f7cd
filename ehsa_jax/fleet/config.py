"""The campaign configuration: ``[campaign]``, ``[scenario]`` and ``[faults]`` of a TOML file.

Layout (``configs/paper.toml``, ``configs/quick.toml``)::

    [campaign]
    pair = "nominal.toml"        # pair file, relative to this file
    aircraft = 10                # fleet size
    flights = 100                # flights per aircraft
    seed = 0                     # PRNG seed of the fleet parameters and of every flight
    chunk = 5                    # flights per chunk (memory ∝ chunk × aircraft; flights % chunk == 0)
    checkpoint_every = 20        # flights between checkpoints (a multiple of chunk; 0 = none)
    dtype = "float32"            # "float32" (sweeps) or "float64"
    warmup_s = 0.5               # settling before each window / check, not recorded [s]
    test_aircraft = [9, 10]      # aircraft (1-based) of the dataset's test split
    gust_exceedance_n = 2000.0   # |F_d| level whose up-crossings count as gust exceedances [N]
    shard = true                 # spread the aircraft (or the records) over all devices (jax.sharding)
    solver = "heun"              # integration scheme of the windows and checks (ehsa_jax.simulate:
    dt_s = 1.0e-4                # "heun", "etd_heun", "rk4") and its largest step [s]; "etd_heun" at
                                 # 2e-4 s: half the vector-field evaluations, unstable with the jet on
                                 # its nozzle stop (ehsa_jax.simulate "Solvers": not for jet-pipe faults)
    tolerances = "tolerances.toml"  # optional: production tolerance bands the fleet is drawn from,
                                 # relative to this file (default: the shipped configs/tolerances.toml,
                                 # ehsa_jax.tolerances)

    [scenario]                   # ehsa_jax.scenario.settings.from_dict (windows in [scenario.windows])

    [faults]                     # the fault models' table (`ehsa_jax.faults.config.parse_faults`):
    onset_min_flight = 50        # exclusive, onset window, and one [faults.<mode>] per mode with the
    [faults.backlash]            # aircraft that carry it (aircraft = [...] or count = n) and constants
    aircraft = [3, 6, 9]

    [[faults.campaign]]          # one run-to-failure campaign per entry (`FaultCampaign`)
    name = "backlash"            # its folder under <out>/faults/ (letters, digits, _ and -)
    modes = ["backlash"]         # the modes flown in it (one by default; several at once allowed):
                                 # the [faults] table restricted to them gives its fault models
    max_flights = 4000           # cap: the campaign stops when every faulty aircraft has failed or here
    window_every = 20            # reduced schedule (ehsa_jax.fleet.schedule): windows every N-th flight
    check_every = 1              # and checks every M-th (N, M divide chunk) while every fault is
    dense_above_pct = 10.0       # below this % of critical; every flight after
    dense_from_onset = true      # and from the chunk that holds the earliest drawn onset on (default false)
    usage_every = 1              # and, while sparse, a usage track of their own for the first two
                                 # flights of every usage_every (1, or even); the others repeat them
    controls = false             # false: fly only the faulty aircraft (the healthy controls' records
                                 # are the healthy campaign's: same seed, fleet and flights); default true
    chunk = 30                   # flights per chunk of this campaign (default campaign.chunk): fewer
                                 # aircraft, longer chunks, the same batch size

Every value is checked here; errors are `ehsa_jax.config.ConfigError` naming the key path, the
value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import jax.numpy as jnp

from .. import params as P
from ..faults import config as FC
from .. import scenario as S
from ..config import CONFIG_DIR, ConfigError, load_pair, load_toml
from ..tolerances import TOLERANCES, Band, load_tolerances

DTYPES = ("float32", "float64")
MODES = FC.MODES
"""Fault-mode names (`ehsa_jax.faults.config.MODES`), in the order of `ehsa_jax.io.T_VARS`."""


@dataclasses.dataclass(frozen=True)
class FaultCampaign:
    """One run-to-failure campaign of a `CampaignConfig` (module doc, ``[[faults.campaign]]``).

    ``spec``: the `ehsa_jax.faults.FaultSpec` of the ``[faults]`` table restricted to ``modes``
    (which aircraft carry which mode, onsets, constants). The reduction (``window_every`` N,
    ``check_every`` M, ``dense_above_pct``, ``usage_every``) is documented in
    `ehsa_jax.fleet.schedule` ("Reduced schedule").
    """

    name: str
    modes: tuple[str, ...]
    max_flights: int
    spec: FC.FaultSpec
    window_every: int = 1
    check_every: int = 1
    dense_above_pct: float = 0.0  # [% of critical]
    controls: bool = True  # fly the healthy controls too (false: the faulty aircraft only)
    chunk: int = 0  # flights per chunk (0: the campaign's chunk)
    usage_every: int = 1  # while sparse: own usage tracks on 2 flights of every usage_every
    dense_from_onset: bool = False  # dense from the chunk that holds the earliest drawn onset on

    def identity(self) -> dict:
        """What names this campaign in ``campaign.json`` (with the whole configuration; ``usage_every``
        only where it reduces and ``dense_from_onset`` only where set, so that campaigns flown before
        they existed keep their identity)."""
        out = dict(name=self.name, modes=list(self.modes), max_flights=self.max_flights,
                   window_every=self.window_every, check_every=self.check_every,
                   dense_above_pct=self.dense_above_pct, controls=self.controls, chunk=self.chunk)
        if self.usage_every != 1:
            out["usage_every"] = self.usage_every
        if self.dense_from_onset:
            out["dense_from_onset"] = True
        return out

    def usage_slots(self, chunk: int) -> tuple[tuple[int, ...], tuple[int, ...]] | None:
        """The flights of a sparse chunk of ``chunk`` flights that get a usage track of their own, and
        for every flight of the chunk the position among them of the one whose usage it takes
        (None: every flight its own). With ``usage_every`` U: flights 0 and 1 of every U (one per
        active actuator); flight f takes that of flight U⌊f/U⌋ + f mod 2."""
        u = self.usage_every
        if u == 1:
            return None
        own = tuple(b + j for b in range(0, chunk, u) for j in (0, 1))
        return own, tuple(2 * (f // u) + f % 2 for f in range(chunk))


@dataclasses.dataclass(frozen=True)
class CampaignConfig:
    """A validated campaign configuration (hashable: it is static in the jitted chunk step)."""

    pair: str
    aircraft: int
    flights: int
    seed: int
    chunk: int
    checkpoint_every: int
    dtype: str
    warmup_s: float
    test_aircraft: tuple[int, ...]
    gust_exceedance_n: float
    shard: bool
    spreads: tuple[Band, ...]  # production tolerance bands (ehsa_jax.tolerances)
    scenario: S.ScenarioSettings
    source: str = ""  # the configuration as JSON (dataset attribute)
    faults: tuple[FaultCampaign, ...] = ()
    checkpoint_keep: int = 3  # newest checkpoints kept (older ones are deleted)
    solver: str = "heun"  # integration scheme of the records (ehsa_jax.simulate.SOLVERS)
    dt_s: float = 1.0e-4  # largest integration step of the records [s]

    @property
    def jnp_dtype(self):
        return jnp.dtype(self.dtype)

    @property
    def n_chunks(self) -> int:
        return self.flights // self.chunk

    def chunk_of(self, fc: "FaultCampaign | None") -> int:
        """Flights per chunk of fault campaign ``fc`` (its own ``chunk``, else ``chunk``; None: healthy)."""
        return self.chunk if fc is None or not fc.chunk else fc.chunk

    def replace(self, **kw) -> "CampaignConfig":
        """A copy with some fields replaced (validated again where it matters: `validate_campaign`)."""
        return validate_campaign(dataclasses.replace(self, **kw))


_INT = dict(aircraft=(1, 100000), flights=(1, 100000), seed=(0, 2**31 - 1), chunk=(1, 10000),
            checkpoint_every=(0, 100000))
_FLOAT = dict(warmup_s=(0.0, 10.0), gust_exceedance_n=(0.0, 1e7), dt_s=(1.0e-6, 1.0e-3))
_KEYS = {"pair", "dtype", "test_aircraft", "shard", "checkpoint_keep", "tolerances", "solver", *_INT, *_FLOAT}
_FC_KEYS = {"name", "modes", "max_flights", "window_every", "check_every", "dense_above_pct", "controls", "chunk",
            "usage_every", "dense_from_onset"}
CAMPAIGN_SOLVERS = ("heun", "etd_heun", "rk4")
"""Schemes a campaign may integrate its records with (`ehsa_jax.simulate.SOLVERS` less the reference)."""


def _int(where: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{where} = {v!r}: expected an integer")
    if not lo <= v <= hi:
        raise ConfigError(f"{where} = {v} is out of range [{lo}, {hi}]")
    return v


def parse_fault_campaigns(table: Any, n_aircraft: int) -> tuple[FaultCampaign, ...]:
    """Validate ``[faults]``: its ``[[faults.campaign]]`` entries (module doc), each with the fault
    models' table restricted to its modes (`ehsa_jax.faults.parse_faults`). A ``[faults]`` table with
    modes but no campaign list is one campaign, named ``faults``, of every mode it lists.

    **Raises:** `ConfigError` naming the entry, key and value.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"faults = {table!r}: expected a table")
    models_table = {k: v for k, v in table.items() if k != "campaign"}
    entries = table.get("campaign")
    if entries is None:
        listed = [m for m in MODES if m in models_table]
        if not listed:
            return ()
        raise ConfigError(f"faults: modes {listed} are given but no [[faults.campaign]] flies them "
                          "(add one with name, modes and max_flights)")
    if isinstance(entries, dict):
        entries = [entries]
    if not isinstance(entries, list):
        raise ConfigError(f"faults.campaign = {entries!r}: expected an array of tables [[faults.campaign]]")
    out, names = [], set()
    for i, e in enumerate(entries):
        w = f"faults.campaign[{i}]"
        if not isinstance(e, dict):
            raise ConfigError(f"{w} = {e!r}: expected a table")
        unknown = sorted(set(e) - _FC_KEYS)
        if unknown:
            raise ConfigError(f"{w}: unknown key(s) {unknown}; allowed: {sorted(_FC_KEYS)}")
        name = e.get("name")
        if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_-" for c in name):
            raise ConfigError(f"{w}.name = {name!r}: expected a folder name (letters, digits, _ and -)")
        if name in names or name == "healthy":
            raise ConfigError(f"{w}.name = {name!r} is used twice (or is the reserved 'healthy')")
        names.add(name)
        w = f"faults.campaign[{name}]"
        modes = e.get("modes", [name])
        if isinstance(modes, str):
            modes = [modes]
        if not isinstance(modes, list) or not modes or any(m not in MODES for m in modes) or len(set(modes)) != len(modes):
            raise ConfigError(f"{w}.modes = {modes!r}: expected distinct fault modes among {', '.join(MODES)}")
        missing = [m for m in modes if m not in models_table]
        if missing:
            raise ConfigError(f"{w}.modes: no table [faults.{missing[0]}] says which aircraft carry {missing[0]!r}")
        sub = {k: v for k, v in models_table.items() if k not in MODES or k in modes}
        spec = FC.parse_faults(sub, "faults", n_aircraft)
        if sum(m.count for m in spec.modes) == 0:
            raise ConfigError(f"{w}: no aircraft carries a fault (count = 0 for {modes})")
        if "max_flights" not in e:
            raise ConfigError(f"{w}: missing key 'max_flights'")
        mf = _int(f"{w}.max_flights", e["max_flights"], 1, 1000000)
        _check_onsets(spec, models_table, modes, w, mf)
        we = _int(f"{w}.window_every", e.get("window_every", 1), 1, 10000)
        ce = _int(f"{w}.check_every", e.get("check_every", 1), 1, 10000)
        dp = e.get("dense_above_pct", 0.0)
        if isinstance(dp, bool) or not isinstance(dp, (int, float)) or not math.isfinite(dp) or not 0.0 <= dp <= 100.0:
            raise ConfigError(f"{w}.dense_above_pct = {dp!r}: expected a finite number in [0, 100] (% of critical)")
        controls = e.get("controls", True)
        if not isinstance(controls, bool):
            raise ConfigError(f"{w}.controls = {controls!r}: expected true or false")
        chunk = _int(f"{w}.chunk", e.get("chunk", 0), 0, 10000)
        from_onset = e.get("dense_from_onset", False)
        if not isinstance(from_onset, bool):
            raise ConfigError(f"{w}.dense_from_onset = {from_onset!r}: expected true or false")
        ue = _int(f"{w}.usage_every", e.get("usage_every", 1), 1, 10000)
        if ue != 1 and ue % 2:
            raise ConfigError(f"{w}.usage_every = {ue}: expected 1 or an even number (each block of flights "
                              "keeps one usage track per active actuator)")
        if ue != 1 and we % ue:
            raise ConfigError(f"{w}.usage_every = {ue} must divide {w}.window_every = {we} (an in-flight window "
                              "is flown on a flight with a usage track of its own)")
        out.append(FaultCampaign(name=name, modes=tuple(modes), max_flights=mf, spec=spec, window_every=we,
                                 check_every=ce, dense_above_pct=float(dp), controls=controls, chunk=chunk,
                                 usage_every=ue, dense_from_onset=from_onset))
    return tuple(out)


def _check_onsets(spec: FC.FaultSpec, models_table: dict, modes, where: str, max_flights: int) -> None:
    """Refuse a campaign in which a carried mode can never appear.

    A fault appears after its onset flight (0-based; `ehsa_jax.faults.base.AbstractFault.step`)
    and a record shows the fault state at the start of its flight, so within ``max_flights``
    flights (0 .. max_flights - 1) the latest onset that any record sees is ``max_flights - 2``.
    An earliest onset later than that flies the whole campaign healthy.
    """
    for m in spec.modes:
        if m.name not in modes or not m.count or m.onset_min <= max_flights - 2:
            continue
        own = isinstance(models_table.get(m.name), dict) and "onset_min_flight" in models_table[m.name]
        key = f"faults.{m.name}.onset_min_flight" if own else "faults.onset_min_flight"
        raise ConfigError(
            f"{key} = {m.onset_min}: the {m.name} fault of {where} can never appear within "
            f"{where}.max_flights = {max_flights} (a fault appears after its onset flight, 0-based, so the "
            f"onset must be at most max_flights - 2 = {max_flights - 2}); lower the onset or raise max_flights")


def validate_campaign(c: CampaignConfig) -> CampaignConfig:
    """Relations between values: chunking, checkpoints, test aircraft (single values: `parse_campaign`)."""
    w = "campaign"
    if c.chunk > c.flights:
        raise ConfigError(f"{w}.chunk = {c.chunk} is more flights than the campaign has ({w}.flights = {c.flights})")
    if c.flights % c.chunk:
        raise ConfigError(f"{w}.flights = {c.flights} is not a multiple of {w}.chunk = {c.chunk} "
                          "(every chunk has the same shape, so that a resumed run is bit-identical)")
    if c.checkpoint_every:
        if c.checkpoint_every % c.chunk:
            raise ConfigError(f"{w}.checkpoint_every = {c.checkpoint_every} must be a multiple of {w}.chunk = {c.chunk}")
        if c.checkpoint_every > c.flights:
            raise ConfigError(f"{w}.checkpoint_every = {c.checkpoint_every} is more flights than fit in the campaign "
                              f"({w}.flights = {c.flights})")
    bad = [u for u in c.test_aircraft if not 1 <= u <= c.aircraft]
    if bad:
        raise ConfigError(f"{w}.test_aircraft = {list(c.test_aircraft)}: aircraft {bad} do not exist (1..{c.aircraft})")
    if len(set(c.test_aircraft)) != len(c.test_aircraft):
        raise ConfigError(f"{w}.test_aircraft = {list(c.test_aircraft)} has duplicates")
    if c.dtype not in DTYPES:
        raise ConfigError(f"{w}.dtype = {c.dtype!r} is not allowed; allowed: {', '.join(DTYPES)}")
    if c.checkpoint_keep < 1:
        raise ConfigError(f"{w}.checkpoint_keep = {c.checkpoint_keep} must be at least 1")
    if c.solver not in CAMPAIGN_SOLVERS:
        raise ConfigError(f"{w}.solver = {c.solver!r} is not allowed; allowed: {', '.join(CAMPAIGN_SOLVERS)}")
    for fc in c.faults:
        f = f"faults.campaign[{fc.name}]"
        chunk, where = (fc.chunk, f"{f}.chunk") if fc.chunk else (c.chunk, f"{w}.chunk")
        if fc.max_flights % chunk:
            raise ConfigError(f"{f}.max_flights = {fc.max_flights} is not a multiple of {where} = {chunk}")
        for k in ("window_every", "check_every", "usage_every"):
            if chunk % getattr(fc, k):
                raise ConfigError(f"{f}.{k} = {getattr(fc, k)} must divide {where} = {chunk} "
                                  "(the reduced chunk has the same slots in every chunk)")
    return c


def parse_campaign(doc: dict[str, Any], base_dir: Path, *, where: str = "") -> tuple[CampaignConfig, P.PairParams]:
    """Validate a parsed campaign document; return the config and the nominal pair (in its dtype).

    **Raises:** `ConfigError` (module doc).
    """
    allowed = {"campaign", "scenario", "faults", "phm"}  # [phm]: the end-to-end run's settings (ehsa_jax.report)
    if "fleet" in doc:
        raise ConfigError(f"{where}[fleet.spread] is no longer read: the tolerance bands are in configs/tolerances.toml "
                          "(campaign.tolerances names another table)")
    unknown = sorted(set(doc) - allowed)
    if unknown:
        raise ConfigError(f"{where}unknown table(s) {unknown}; allowed: {sorted(allowed)}")
    if "campaign" not in doc:
        raise ConfigError(f"{where}missing table [campaign]")
    camp = doc["campaign"]
    if not isinstance(camp, dict):
        raise ConfigError("campaign: expected a table")
    unknown = sorted(set(camp) - _KEYS)
    if unknown:
        raise ConfigError(f"campaign: unknown key(s) {unknown}; allowed: {sorted(_KEYS)}")
    vals: dict[str, Any] = {}
    for k, (lo, hi) in _INT.items():
        if k not in camp:
            raise ConfigError(f"campaign: missing key {k!r}")
        v = camp[k]
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"campaign.{k} = {v!r}: expected an integer")
        if not lo <= v <= hi:
            raise ConfigError(f"campaign.{k} = {v} is out of range [{lo}, {hi}]")
        vals[k] = v
    defaults = dict(warmup_s=0.5, gust_exceedance_n=2000.0, dt_s=1.0e-4)
    for k, (lo, hi) in _FLOAT.items():
        v = camp.get(k, defaults[k])
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"campaign.{k} = {v!r}: expected a finite number")
        if not lo <= v <= hi:
            raise ConfigError(f"campaign.{k} = {v} is out of range [{lo:g}, {hi:g}]")
        vals[k] = float(v)
    dtype = camp.get("dtype", "float32")
    if dtype not in DTYPES:
        raise ConfigError(f"campaign.dtype = {dtype!r} is not allowed; allowed: {', '.join(DTYPES)}")
    shard = camp.get("shard", True)
    if not isinstance(shard, bool):
        raise ConfigError(f"campaign.shard = {shard!r}: expected true or false")
    test = camp.get("test_aircraft", [])
    if not isinstance(test, list) or any(isinstance(u, bool) or not isinstance(u, int) for u in test):
        raise ConfigError(f"campaign.test_aircraft = {test!r}: expected a list of aircraft numbers (1-based)")
    pair = camp.get("pair", "nominal.toml")
    if not isinstance(pair, str):
        raise ConfigError(f"campaign.pair = {pair!r}: expected a path (string) relative to the config file")
    pair_path = (base_dir / pair).resolve()
    nominal = load_pair(pair_path, dtype=jnp.dtype(dtype))
    tol = camp.get("tolerances")
    if tol is not None and not isinstance(tol, str):
        raise ConfigError(f"campaign.tolerances = {tol!r}: expected a path (string) relative to the config file")
    spreads = load_tolerances((base_dir / tol).resolve() if tol is not None else TOLERANCES, nominal)
    try:
        scen = S.from_dict(doc.get("scenario", {}), "scenario")
    except ValueError as err:
        raise ConfigError(str(err)) from None
    keep = _int("campaign.checkpoint_keep", camp.get("checkpoint_keep", 3), 1, 1000)
    solver = camp.get("solver", "heun")
    if not isinstance(solver, str) or solver not in CAMPAIGN_SOLVERS:
        raise ConfigError(f"campaign.solver = {solver!r} is not allowed; allowed: {', '.join(CAMPAIGN_SOLVERS)}")
    fault_campaigns = parse_fault_campaigns(doc.get("faults", {}), vals["aircraft"])
    cfg = CampaignConfig(
        pair=str(pair_path), dtype=dtype, shard=shard, test_aircraft=tuple(test), spreads=spreads, scenario=scen,
        source=json.dumps(doc, sort_keys=True, default=str), faults=fault_campaigns,
        checkpoint_keep=keep, solver=solver, **vals,
    )
    return validate_campaign(cfg), nominal


def load_campaign(path: str | Path) -> tuple[CampaignConfig, P.PairParams]:
    """Load and validate a campaign TOML file (module doc); the pair path is relative to it.

    A bare name without suffix (``"paper"``, ``"quick"``) that is not a file names a shipped campaign.
    """
    path = Path(path)
    if not path.suffix and len(path.parts) == 1 and not path.exists():
        path = CONFIG_DIR / f"{path}.toml"
    doc = load_toml(path)
    try:
        return parse_campaign(doc, path.resolve().parent)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
