r"""The end-to-end run: campaigns → indicators → detection → classification → prognosis → the results table.

`run(config, out)` (``ehsa-jax run``) does, for one seed:

1. **Campaigns** (`ehsa_jax.fleet.run_campaign`): the healthy fleet and every run-to-failure campaign of
   the configuration, into ``out/fleet`` (a finished campaign whose ``campaign.json`` matches the
   configuration is reused from its checkpoints; a different configuration is an error).
2. **Indicators** (`ehsa_jax.diagnostics.indicators`): the pre-flight-check series of every actuator,
   corrected for the measured operating condition against its own baseline.
3. **Selection** per fault (`ehsa_jax.diagnostics.monitor.select_features`) on the faulty actuators.
4. **Detection** on every actuator with the chosen indicators (three techniques); false alarms
   counted on the healthy fleet and on the healthy part of every faulty actuator's life; the
   detection size (% of critical at the first detection) and delay per case.
5. **Classification**: the Bayesian-regularised MLP, leave one aircraft out, on the points after
   each detection.
6. **Prognosis** per case (`ehsa_jax.prognosis.fleet.prognose_case`): degradation model by symbolic
   regression on the other aircraft, tuned online by RLS, particle filter from detection; α-λ, PH,
   RA, CRA against the true RUL.
7. **Report** in ``out/report/``: ``results.json``, ``results.md`` and the figures.

Only measured quantities enter steps 2–6 (`ehsa_jax.diagnostics.selection.check_measurable`); the
truth (fault sizes, onset, end of life, fluid temperature) is used to score and to train on the
*other* aircraft, never for the actuator being diagnosed.

**PHM settings** come from the optional ``[phm]`` table of the campaign file (`PHMSettings`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import ConfigError, load_toml
from .faults.config import MODES

TARGETS: dict[str, dict[str, float]] = {
    "crack": dict(detection_size_pct=15.3, ra_mean=0.88, cra=0.845, ph_fh=44.0),
    "demagnetization": dict(detection_size_pct=18.9, ra_mean=0.862, cra=0.834, ph_fh=42.0),
    "jet_pipe": dict(detection_size_pct=13.4, ra_mean=0.823, cra=0.802),
    "backlash": dict(detection_size_pct=8.7, ra_mean=0.74, cra=0.866, ph_fh=500.0),
}
"""The paper's figures (§11.4–11.7), the floor of each case: detection at no more than the size, RA,
CRA and PH at least the value (no PH is given for the jet pipe)."""

CLASSIFICATION_TARGET = 0.95


@dataclasses.dataclass(frozen=True)
class PHMSettings:
    """The ``[phm]`` table (all optional).

    - ``n_baseline``: baseline points per actuator [-] (the paper: 100); default
      min(100, 2 × ``faults.onset_min_flight``): two check points per flight, and no fault starts
      before that flight, so the baseline is healthy by the campaign's design.
    - ``window``: points of the overlap techniques' recent window; default min(20, ``n_baseline`` / 2).
    - ``confidence`` (0.95), ``joint`` (true: the band covers ``confidence`` of the monitored
      indicators together), ``overlap_threshold`` (0.10), ``band_persistence`` ([5, 5]):
      `ehsa_jax.diagnostics.detection.DetectionConfig`.
    - ``technique``: the technique whose first detection starts the classifier and the particle
      filter: ``band``, ``error_overlap`` or ``distance_overlap`` (default ``band``).
    - ``correct``: condition correction of the indicators (default true).
    - ``classifier_width`` (10), ``classifier_depth`` (1): the MLP.
    - ``features``: ``{mode: indicator}`` to fix a mode's indicator instead of selecting it.
    - ``prognosis``: ``{mode: {setting: value}}``, a fault case's
      `ehsa_jax.prognosis.fleet.PrognosisConfig` settings where they differ from its defaults
      (e.g. ``[phm.prognosis.crack]`` ``alignment = "end_of_life"``).
    """

    n_baseline: int | None = None
    confidence: float = 0.95
    joint: bool = True
    window: int | None = None
    overlap_threshold: float = 0.10
    band_persistence: tuple[int, int] = (5, 5)
    technique: str = "band"
    correct: bool = True
    classifier_width: int = 10
    classifier_depth: int = 1
    features: tuple[tuple[str, str], ...] = ()
    prognosis: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = ()

    def prognosis_of(self, mode: str) -> dict:
        """The ``PrognosisConfig`` settings of one fault case (empty: the defaults)."""
        return {k: v for k, v in dict(self.prognosis).get(mode, ())}


_PHM_KEYS = {f.name for f in dataclasses.fields(PHMSettings)}


def parse_phm(table: dict | None) -> PHMSettings:
    """`PHMSettings` from a ``[phm]`` table; errors name the key, the value and what is allowed."""
    from .diagnostics.detection import TECHNIQUES

    table = dict(table or {})
    unknown = sorted(set(table) - _PHM_KEYS)
    if unknown:
        raise ConfigError(f"phm: unknown key(s) {unknown}; allowed: {sorted(_PHM_KEYS)}")
    if "band_persistence" in table:
        table["band_persistence"] = tuple(table["band_persistence"])
    if "features" in table:
        f = table["features"]
        if not isinstance(f, dict) or any(k not in MODES for k in f):
            raise ConfigError(f"phm.features must map fault modes {list(MODES)} to indicators, got {f!r}")
        table["features"] = tuple(sorted(f.items()))
    if "prognosis" in table:
        table["prognosis"] = _parse_prognosis(table["prognosis"])
    s = PHMSettings(**table)
    if not isinstance(s.joint, bool):
        raise ConfigError(f"phm.joint = {s.joint!r}; allowed: true or false")
    if s.technique not in TECHNIQUES:
        raise ConfigError(f"phm.technique = {s.technique!r}; allowed: {', '.join(TECHNIQUES)}")
    if s.n_baseline is not None and (not isinstance(s.n_baseline, int) or s.n_baseline < 10):
        raise ConfigError(f"phm.n_baseline = {s.n_baseline!r}; allowed: an integer >= 10")
    if s.window is not None and (not isinstance(s.window, int) or s.window < 2):
        raise ConfigError(f"phm.window = {s.window!r}; allowed: an integer >= 2")
    return s


def _parse_prognosis(table) -> tuple:
    """``phm.prognosis``: per fault mode, `PrognosisConfig` settings, each checked by building the config."""
    from .prognosis.fleet import PrognosisConfig

    if not isinstance(table, dict) or any(k not in MODES or not isinstance(v, dict) for k, v in table.items()):
        raise ConfigError(f"phm.prognosis must map fault modes {list(MODES)} to tables of settings, got {table!r}")
    allowed = {f.name for f in dataclasses.fields(PrognosisConfig)}
    out = []
    for mode, settings in sorted(table.items()):
        unknown = sorted(set(settings) - allowed)
        if unknown:
            raise ConfigError(f"phm.prognosis.{mode}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in settings.items()}
        try:
            PrognosisConfig(**kw)
        except ValueError as err:
            raise ConfigError(f"phm.prognosis.{mode}: {err}") from None
        out.append((mode, tuple(sorted(kw.items()))))
    return tuple(out)


def load_run_config(path: str | Path):
    """``(campaign config, nominal pair, PHMSettings, config hash)`` from a campaign TOML with ``[phm]``."""
    from .fleet.config import parse_campaign

    path = Path(path)
    if not path.suffix and len(path.parts) == 1 and not path.exists():
        from .config import CONFIG_DIR

        path = CONFIG_DIR / f"{path}.toml"
    doc = load_toml(path)
    phm = parse_phm(doc.pop("phm", None))
    try:
        cfg, nominal = parse_campaign(doc, path.resolve().parent)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return cfg, nominal, phm, digest


# --------------------------------------------------------------------------------------------------
# the steps


def _campaigns(cfg, nominal, out: Path, progress: bool):
    """Run or reuse every campaign; ``(healthy dataset, {campaign name: dataset}, timings)``."""
    from .fleet import run_campaign

    fleet_dir = out / "fleet"
    t0 = time.perf_counter()
    res = run_campaign(cfg, nominal, fleet_dir, resume=True, progress=progress)
    wall = time.perf_counter() - t0
    if res.dataset is None or any(r.dataset is None for r in res.faults.values()):
        raise RuntimeError("a campaign did not finish")
    return res.dataset, {k: r.dataset for k, r in res.faults.items()}, dict(
        campaigns_wall_s=wall, campaigns={"healthy": res.timings, **{k: r.timings for k, r in res.faults.items()}})


def _campaign_walls(per_campaign: dict) -> dict:
    """Per campaign (``{name: run_campaign's timings}``): its wall time in this run [s], the flights
    it flew in this run and those it holds (restored ones included), and the aircraft flown."""
    out = {}
    for name, t in per_campaign.items():
        held = int(t.get("flights_flown", 0))
        out[name] = dict(wall_s=float(t.get("wall_s", float("nan"))), flights_this_run=held - int(t.get("resumed_from", 0)),
                         flights=held, aircraft=int(t.get("aircraft_flown", 0)))
    return out


def _campaigns_line(r: dict) -> str:
    """``campaigns 370 s (healthy 120 s, 100 flights × 10 aircraft; ...)``; the total alone without the parts."""
    total = f"campaigns {r['timings']['campaigns_wall_s']:.0f} s"
    parts = r["timings"].get("campaigns")
    if not parts:
        return total
    return total + " (" + "; ".join(
        f"{name} {_fmt(c['wall_s'], '.0f')} s, {c['flights_this_run']} flights × {c['aircraft']} aircraft" +
        (f" flown, {c['flights']} held" if c["flights_this_run"] != c["flights"] else "")
        for name, c in parts.items()) + ")"


def _n_baseline(cfg, phm: PHMSettings) -> int:
    if phm.n_baseline is not None:
        return phm.n_baseline
    onset = min((fc.spec.mode(m).onset_min for fc in cfg.faults for m in fc.modes), default=50)
    return int(max(10, min(100, 2 * onset)))


FA_GROUPS: tuple[str, ...] = ("healthy_fleet", "before_onset", "siblings")
"""Where healthy points come from: the healthy campaign's actuators, every faulty actuator before
its onset, and the healthy actuator of a faulty aircraft after that aircraft's onset (it shares the
surface, the fluid and, for the LVDT difference, the faulty partner's rod)."""


def _false_alarms(series, detections, technique_names) -> dict:
    """Alarms on healthy points (`FA_GROUPS`): in total, per technique and per group [1/1000 FH]."""
    events = np.zeros((len(FA_GROUPS), len(technique_names)), int)
    hours = np.zeros(len(FA_GROUPS))
    for s, d in zip(series, detections):
        healthy = ~np.any(s.truth.size_pct > 0, axis=1)
        if s.truth.mode >= 0:  # up to the onset only
            healthy &= np.cumsum(~healthy) == 0
            g = 1
        elif s.campaign.endswith(":sibling"):  # before the onset its flights are the healthy campaign's
            healthy &= s.t_fh >= s.truth.t_onset_fh
            g = 2
        else:
            g = 0
        for j in range(len(technique_names)):
            f = d.flags[j] & d.valid[j] & healthy
            prev = np.concatenate([[False], f[:-1]])
            events[g, j] += int(np.sum(f & ~prev))
        mon = d.valid[0] & healthy
        # every flight's air time once: two check points per flight
        flights = np.unique(s.flight[mon])
        hours[g] += float(sum(s.air_h[np.searchsorted(s.flight, k)] for k in flights))

    def rate(e, h):
        return 1000.0 * e / h if h > 0 else float("nan")

    total_h = float(hours.sum())
    per = {name: rate(events[:, j].sum(), total_h) for j, name in enumerate(technique_names)}
    groups = {grp: dict(events={n: int(e) for n, e in zip(technique_names, events[g])}, monitored_fh=float(hours[g]),
                        per_1000fh=rate(events[g].sum(), hours[g]))
              for g, grp in enumerate(FA_GROUPS)}
    return dict(total=float(sum(per.values())), per_technique=per,
                events={n: int(e) for n, e in zip(technique_names, events.sum(axis=0))}, monitored_fh=total_h,
                groups=groups)


def _case_detection(series, detections, mode_idx: int, tech: int) -> dict:
    """Detection size and delay over the actuators that carry the mode (at the first detection)."""
    rows = []
    for s, d in zip(series, detections):
        if s.truth.mode != mode_idx:
            continue
        k = int(d.first[tech])
        healthy_before = np.cumsum(np.any(s.truth.size_pct > 0, axis=1)) == 0
        early = k >= 0 and healthy_before[k]
        rows.append(dict(
            unit=s.unit, actuator=s.actuator, detected=bool(k >= 0), false_before_onset=bool(early),
            detection_size_pct=float(s.truth.size_pct[k, mode_idx]) if k >= 0 else float("nan"),
            detection_fh=float(s.t_fh[k]) if k >= 0 else float("nan"),
            detection_delay_fh=float(s.t_fh[k] - s.truth.t_onset_fh) if k >= 0 else float("nan"),
            eol_fh=s.truth.t_eol_fh))
    det = [r for r in rows if r["detected"] and not r["false_before_onset"]]
    return dict(units=rows,
                detection_size_pct=float(np.mean([r["detection_size_pct"] for r in det])) if det else float("nan"),
                detection_delay_fh=float(np.mean([r["detection_delay_fh"] for r in det])) if det else float("nan"),
                detected=f"{len(det)}/{len(rows)}")


def _classify(series, detections, tech: int, nb: int, phm: PHMSettings, key) -> dict:
    from .diagnostics import classifier as CL
    from .diagnostics import monitor as MON

    x, y, g = MON.classification_rows(series, detections, tech, nb, correct=phm.correct)
    present = sorted(set(y.tolist()))
    if len(np.unique(g)) < 2 or len(present) < 2:
        return dict(classification_accuracy=float("nan"), confusion_matrix=[], note="fewer than 2 aircraft or classes detected")
    import jax.numpy as jnp

    cfg = CL.TrainConfig(width=phm.classifier_width, depth=phm.classifier_depth)
    res = CL.leave_one_group_out(key, jnp.asarray(x), jnp.asarray(y), jnp.asarray(g), len(MODES), config=cfg)
    return dict(classification_accuracy=float(res.accuracy), confusion_matrix=np.asarray(res.confusion).tolist(),
                classes=list(MODES), group_accuracy={int(a): float(b) for a, b in zip(res.group_ids, res.group_accuracy)},
                n_rows=int(x.shape[0]), features=list(series[0].names))


def _prognose(series, detections, mode_idx: int, feature: str, tech: int, nb: int, phm: PHMSettings, key,
              config: dict | None = None):
    from .diagnostics import monitor as MON
    from .faults.models import CLASSES
    from .prognosis import fleet as PF

    trajs = []
    sign = 1.0
    carriers = [(s, d) for s, d in zip(series, detections) if s.truth.mode == mode_idx]
    his = [MON.monitored_indicators(s, [feature], nb, correct=phm.correct)[:, 0] for s, _ in carriers]
    # the direction in which the indicator moves towards failure, from the fleet's run-to-failure lives
    ends = [h[-1] for h in his if h.size]
    if ends and np.median(ends) < 0:
        sign = -1.0
    for (s, d), h in zip(carriers, his):
        if not np.isfinite(s.truth.t_eol_fh):
            continue
        # one point per flight: the two lanes' check points averaged
        t, y = _per_flight(s, h)
        _, size = _per_flight(s, s.truth.size_pct[:, mode_idx])
        k = int(d.first[tech])
        trajs.append(PF.Trajectory(unit=s.unit, t_fh=t.astype(float), y=sign * y.astype(float),
                                   t_detect_fh=float(s.t_fh[k]) if k >= 0 else float("nan"),
                                   t_eol_fh=float(s.truth.t_eol_fh), t_onset_fh=float(s.truth.t_onset_fh),
                                   size_pct=size, fail_size_pct=100.0 * CLASSES[MODES[mode_idx]].failure_fraction))
    if len(trajs) < 2:
        return None, trajs, sign
    return PF.prognose_case(trajs, key, PF.PrognosisConfig(**(config or {}))), trajs, sign


def _per_flight(s, h):
    """One value per flight (the two lanes' check points averaged): ``(t_fh, values)``."""
    t, inv = np.unique(s.t_fh, return_inverse=True)
    return t, np.bincount(inv, weights=h) / np.bincount(inv)


def _confounders(healthy, faulty, siblings, series, detections, chosen: dict, nb: int, phm: PHMSettings) -> dict:
    """What moves the chosen indicators besides the fault, measured against each case's signature.

    - ``temperature``: the indicators' slope against the (unmeasured) fluid temperature on healthy
      baselines, raw and after the condition correction [% of baseline mean per K; for the absolute
      indicators their unit per K] (`indicators.confounder_report`).
    - ``manufacturing``: the spread of the healthy actuators' baseline means over the fleet, as a
      coefficient of variation [%] and in units of the signature at 15 % of critical (the median
      health indicator of the carriers there): what a fleet-wide threshold would have to absorb and
      the per-actuator baseline removes.
    - ``standby``: the healthy sibling of each faulty actuator (same aircraft, same surface): its
      health indicator over the carrier's last 20 % of life in units of its own baseline spread, and
      its detections.
    """
    from .diagnostics import indicators as IND
    from .diagnostics import monitor as MON
    from .diagnostics.detection import TECHNIQUES

    tech = TECHNIQUES.index(phm.technique)
    out = {"temperature": IND.confounder_report(healthy, nb)}
    names = healthy[0].names if healthy else ()
    man, stand = {}, {}
    for mode, feat in chosen.items():
        m = MODES.index(mode)
        j = names.index(feat)
        means = np.array([s.x[:nb, j].mean() for s in healthy if s.n >= nb])
        sig15 = []
        for s in faulty:
            if s.truth.mode != m:
                continue
            hi = MON.monitored_indicators(s, [feat], nb, correct=phm.correct)[:, 0]
            k = np.flatnonzero(s.truth.size_pct[:, m] >= 15.0)
            if k.size:
                sig15.append(abs(hi[k[0]]))
        unit_scale = MON.ABSOLUTE[feat][1] if feat in MON.ABSOLUTE else 100.0 / abs(means.mean())
        spread = float(np.std(means, ddof=1) * unit_scale) if means.size > 1 else float("nan")
        man[mode] = dict(feature=feat, fleet_cv_pct=float(100 * np.std(means, ddof=1) / abs(means.mean()))
                         if means.size > 1 else float("nan"), fleet_spread=spread, unit=MON.indicator_unit(feat),
                         signature_at_15pct=float(np.median(sig15)) if sig15 else float("nan"),
                         spread_over_signature=float(spread / np.median(sig15)) if sig15 else float("nan"))
        rows = []
        for sib in siblings:
            carrier = next((s for s in faulty if s.unit == sib.unit and s.campaign == sib.campaign.split(":")[0]
                            and s.truth.mode == m), None)
            if carrier is None or not np.isfinite(carrier.truth.t_eol_fh):
                continue
            hi, sd = MON.health_indicator(sib, nb, correct=phm.correct)
            t0 = carrier.truth.t_onset_fh + 0.8 * (carrier.truth.t_eol_fh - carrier.truth.t_onset_fh)
            late = sib.t_fh >= t0
            d = next((dd for ss, dd in zip(series, detections) if ss is sib), None)
            rows.append(dict(unit=sib.unit, actuator=sib.actuator,
                             late_shift_sd=float(np.median(hi[late, j]) / sd[j]) if late.any() and sd[j] > 0 else float("nan"),
                             detected=bool(d is not None and d.first[tech] >= 0)))
        stand[mode] = rows
    out["manufacturing"], out["standby"] = man, stand
    return out


def _denoise_report(faulty, m: int, feature: str, nb: int, phm: PHMSettings) -> dict:
    """Signal-to-noise ratio of the chosen indicator's per-flight series against the true fault size
    (`ehsa_jax.diagnostics.denoise.snr_db` with the true trend, best delay ≤ 5 flights): raw, after
    minimum-entropy deconvolution and after a trailing 5-flight moving average [dB], mean over the
    carriers. The per-flight series is deconvolved (not the raw signals, which are not stored:
    docs/dataset.md §2)."""
    import jax.numpy as jnp

    from .diagnostics import denoise as DN
    from .diagnostics import monitor as MON

    rows = []
    for s in faulty:
        if s.truth.mode != m:
            continue
        hi = MON.monitored_indicators(s, [feature], nb, correct=phm.correct)[:, 0]
        _, y = _per_flight(s, hi)
        _, size = _per_flight(s, s.truth.size_pct[:, m])
        if y.size < 16 or np.ptp(size) == 0:
            continue
        yj, sj = jnp.asarray(y), jnp.asarray(size)
        fl = int(min(30, y.size // 4))
        rows.append(dict(
            raw=float(DN.snr_db(yj, sj, max_delay=5)),
            med=float(DN.snr_db(DN.med_denoise(yj, filter_length=fl), sj, max_delay=5, skip=fl)),
            moving_average=float(DN.snr_db(DN.moving_average(yj, 5), sj, max_delay=5, skip=4))))
    if not rows:
        return {}
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    return dict(snr_db=mean, gain_db_med=mean["med"] - mean["raw"], gain_db_moving_average=mean["moving_average"] - mean["raw"],
                n_units=len(rows), filter="MED on the per-flight series, length min(30, N/4)")


def _check_targets(case: str, c: dict) -> dict:
    t = TARGETS.get(case, {})
    out = {}
    for k, v in t.items():
        got = c.get(k, float("nan"))
        ok = (got <= v) if k == "detection_size_pct" else (got >= v)
        out[k] = dict(target=v, value=got, met=bool(np.isfinite(got) and ok))
    return out


def run(config: str | Path = "paper", out: str | Path = "out/run", *, progress: bool = True, seed: int | None = None,
        figures: bool = True, log=print) -> dict:
    """The whole run for one seed (module doc); returns the ``results.json`` dict."""
    import jax

    from .diagnostics import detection as DET
    from .diagnostics import indicators as IND
    from .diagnostics import monitor as MON

    t_start = time.perf_counter()
    cfg, nominal, phm, digest = load_run_config(config)
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=int(seed))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log(f"run: {config} (config {digest}), seed {cfg.seed}, output {out}")
    healthy_ds, fault_ds, timings = _campaigns(cfg, nominal, out, progress)

    nb = _n_baseline(cfg, phm)
    window = phm.window if phm.window is not None else int(min(20, nb // 2))
    log(f"indicators: baseline of {nb} check points per actuator, detection window {window}")
    healthy = IND.actuator_series(healthy_ds)
    faulty, siblings = [], []
    by_key = {(s.unit, s.actuator): s for s in healthy}
    for name, ds in fault_ds.items():
        free = IND.fault_free_flights(ds)
        ss = [IND.fill_from_healthy(s, by_key[(s.unit, s.actuator)], free.get(s.unit, set()))
              if (s.unit, s.actuator) in by_key else s for s in IND.actuator_series(ds)]
        onset = {s.unit: s.truth.t_onset_fh for s in ss if s.truth.mode >= 0}
        faulty.extend(s for s in ss if s.truth.mode >= 0)
        # the other actuator of a faulty aircraft: healthy, but it shares the surface and the fluid
        siblings.extend(dataclasses.replace(s, campaign=f"{name}:sibling", truth=dataclasses.replace(
            s.truth, t_onset_fh=onset[s.unit])) for s in ss if s.truth.mode < 0 and s.unit in onset)
    series = [s for s in healthy + faulty + siblings if s.n >= nb + window]

    table, chosen = MON.select_features(faulty, nb, correct=phm.correct)
    chosen.update(dict(phm.features))
    monitored = list(dict.fromkeys(chosen[m] for m in MODES if m in chosen))
    log(f"selection: {chosen}; detector on {monitored}")
    dcfg = DET.DetectionConfig(n_baseline=nb, confidence=phm.confidence, joint=phm.joint, window=window,
                               overlap_threshold=phm.overlap_threshold, band_persistence=phm.band_persistence)
    detections = MON.detect_series(series, monitored, dcfg, correct=phm.correct)
    tech = DET.TECHNIQUES.index(phm.technique)
    fa = _false_alarms(series, detections, DET.TECHNIQUES)

    key = jax.random.key(cfg.seed)
    k_cls, k_prog = jax.random.split(key)
    log("classification: leave one aircraft out")
    cls = _classify(series, detections, tech, nb, phm, k_cls)

    cases = {}
    prog_results = {}
    for m, mode in enumerate(MODES):
        if mode not in chosen:
            continue
        c = _case_detection(series, detections, m, tech)
        per_tech = {name: _case_detection(series, detections, m, j)["detection_size_pct"]
                    for j, name in enumerate(DET.TECHNIQUES)}
        log(f"prognosis: {mode} on {chosen[mode]}")
        try:
            pr, trajs, sign = _prognose(series, detections, m, chosen[mode], tech, nb, phm,
                                        jax.random.fold_in(k_prog, m), config=phm.prognosis_of(mode))
            error = None
        except (ValueError, np.linalg.LinAlgError) as err:  # one case's failure is reported, not fatal
            pr, trajs, sign, error = None, [], 1.0, f"{type(err).__name__}: {err}"
            log(f"prognosis: {mode} failed: {error}")
        agg = {} if pr is None else dict(pr.aggregate)
        prog_json = {} if pr is None else pr.to_dict()
        cases[mode] = dict(
            feature=chosen[mode], feature_unit=MON.indicator_unit(chosen[mode]), technique=phm.technique,
            detection_size_pct=c["detection_size_pct"], detection_delay_fh=c["detection_delay_fh"],
            detected=c["detected"], detection_size_pct_by_technique=per_tech,
            ph_fh=agg.get("ph_fh", float("nan")), ra_mean=agg.get("ra_mean", float("nan")),
            cra=agg.get("cra", float("nan")), prognosis=prog_json, units=c["units"], direction=sign,
            degradation=sorted({u.metrics.get("family", "trend") for u in pr.units}) if pr is not None else [],
            prognosis_settings=phm.prognosis_of(mode),
            prognosis_error=error)
        cases[mode]["targets"] = _check_targets(mode, cases[mode])
        prog_results[mode] = (pr, trajs)

    confounders = _confounders(healthy, faulty, siblings, series, detections, chosen, nb, phm)
    denoising = {mode: _denoise_report(faulty, MODES.index(mode), chosen[mode], nb, phm) for mode in chosen}

    results = dict(
        config=str(config), config_hash=digest, seed=int(cfg.seed), n_baseline=nb,
        cases=cases, false_alarms_per_1000fh=fa,
        classification_accuracy=cls.get("classification_accuracy"), confusion_matrix=cls.get("confusion_matrix"),
        classification=cls, classification_target=CLASSIFICATION_TARGET,
        selection=table, chosen_features=chosen, confounders=confounders, denoising=denoising,
        schedules=record_schedules(cfg),
        timings=dict(campaigns_wall_s=timings["campaigns_wall_s"], campaigns=_campaign_walls(timings["campaigns"])),
        wall_s=time.perf_counter() - t_start,
    )
    rep = out / "report"
    rep.mkdir(parents=True, exist_ok=True)
    if figures:
        from .plots import phm as PL

        results["figures"] = PL.report_figures(rep, series, detections, monitored, chosen, prog_results, nb,
                                               technique=tech, correct=phm.correct)
    results["wall_s"] = time.perf_counter() - t_start
    (rep / "results.json").write_text(json.dumps(_jsonable(results), indent=1))
    (rep / "results.md").write_text(results_markdown(results))
    log(f"report: {rep / 'results.json'}, {rep / 'results.md'} ({results['wall_s']:.0f} s)")
    return results


def record_schedules(cfg) -> dict:
    """Which flights of each fault campaign fly their records (`ehsa_jax.fleet.campaign`, "Reduced
    schedule"): ``{name: {modes, check_every, window_every, dense_above_pct, usage_every}}``. A check
    every M-th flight spaces the detector's points M flights apart, so a detection waits for up to
    M flights per point of persistence; ``usage_every`` U > 1: two usage tracks per U flights stand
    for all of them. docs/design.md gives what each cost on the paper's campaigns."""
    return {fc.name: dict(modes=list(fc.modes), check_every=int(fc.check_every), window_every=int(fc.window_every),
                          dense_above_pct=float(fc.dense_above_pct), usage_every=int(fc.usage_every))
            for fc in cfg.faults}


def _schedule_line(schedules: dict) -> str:
    parts = []
    for name, sc in schedules.items():
        usage = sc.get("usage_every", 1)
        if sc["check_every"] == 1 and sc["window_every"] == 1 and usage == 1:
            parts.append(f"{name}: every flight")
            continue
        where = ("the whole life" if sc["dense_above_pct"] >= 100.0
                 else f"until a fault passes {sc['dense_above_pct']:g} % of critical, then every flight")
        tracks = f", usage tracks on 2 of every {usage} flights" if usage > 1 else ""
        parts.append(f"{name}: checks every {sc['check_every']}, windows every {sc['window_every']} flights{tracks}, {where}")
    return "Record schedules (docs/design.md, what a reduced one costs): " + "; ".join(parts) + "."


def seeds_summary(runs: dict[int, dict]) -> dict:
    """The results of several seeds: each one's, and per case the mean, min and max of each figure."""
    seeds = list(runs)
    first = runs[seeds[0]]
    cases = {}
    for mode in first["cases"]:
        row = {}
        for k in ("detection_size_pct", "detection_delay_fh", "ph_fh", "ra_mean", "cra"):
            v = np.array([runs[s]["cases"].get(mode, {}).get(k, np.nan) for s in seeds], float)
            v = v[np.isfinite(v)]
            row[k] = dict(mean=float(v.mean()) if v.size else None, min=float(v.min()) if v.size else None,
                          max=float(v.max()) if v.size else None, n=int(v.size))
        cases[mode] = row
    return dict(seeds=seeds, config_hash=first["config_hash"], cases=cases,
                false_alarms_per_1000fh={s: runs[s]["false_alarms_per_1000fh"]["total"] for s in seeds},
                classification_accuracy={s: runs[s]["classification_accuracy"] for s in seeds},
                by_seed=runs, wall_s=float(sum(r["wall_s"] for r in runs.values())))


def seeds_markdown(summary: dict) -> str:
    """The table of every seed (`seeds_summary`) as Markdown: per case and figure, the target, each
    seed's value, the mean over seeds and on how many seeds the target is met; then the false
    alarms on the healthy fleet and the classification accuracy per seed."""
    runs = summary["by_seed"]
    seeds = list(runs)
    first = runs[seeds[0]]
    head = " | ".join(str(s) for s in seeds)
    lines = [f"# Results over seeds {', '.join(str(s) for s in seeds)} — {first['config']} (config {summary['config_hash']})",
             "", f"| case | figure | target | {head} | mean | met |", "|---" * (len(seeds) + 5) + "|"]
    for mode in first["cases"]:
        cases = [runs[s]["cases"].get(mode, {}) for s in seeds]
        lines.append(f"| {mode} | indicator | | " + " | ".join(str(c.get("feature", "—")) for c in cases) + " | | |")
        for k, (name, unit, spec) in _METRIC_LABELS.items():
            target = TARGETS.get(mode, {}).get(k)
            vals = [c.get(k) for c in cases]
            mean = summary["cases"][mode][k]["mean"]
            if target is None:
                tgt, met = "—", ""
            else:
                tgt = f"{'≤' if k == 'detection_size_pct' else '≥'} {_fmt(target, spec)}"
                met = f"{sum(bool(c.get('targets', {}).get(k, {}).get('met')) for c in cases)}/{len(seeds)}"
            label = f"{name} [{unit}]" if unit else name
            lines.append(f"| {mode} | {label} | {tgt} | " + " | ".join(_fmt(v, spec) for v in vals) +
                         f" | {_fmt(mean, spec)} | {met} |")
    fa = [(runs[s]["false_alarms_per_1000fh"].get("groups") or {}).get("healthy_fleet", {}).get("per_1000fh") for s in seeds]
    lines.append("| all | false alarms, healthy fleet [per 1000 FH] | 0 | " + " | ".join(_fmt(v, ".2f") for v in fa) +
                 f" | | {sum(v == 0.0 for v in fa)}/{len(seeds)} |")
    acc = [runs[s].get("classification_accuracy") for s in seeds]
    target = first.get("classification_target", CLASSIFICATION_TARGET)
    lines.append(f"| all | classification accuracy | ≥ {target} | " + " | ".join(_fmt(v, ".3f") for v in acc) +
                 f" | | {sum(v is not None and v >= target for v in acc)}/{len(seeds)} |")
    lines += ["", "Each seed's own table follows.", ""]
    return "\n".join(lines)


def _jsonable(x: Any):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def _fmt(v, spec=".1f"):
    return "—" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


_METRIC_LABELS = {"detection_size_pct": ("detection size", "% crit.", ".1f"), "ph_fh": ("PH", "FH", ".0f"),
                  "ra_mean": ("RA", "", ".3f"), "cra": ("CRA", "", ".3f")}


def _shortfall(key: str, target: float, value) -> str:
    """How far ``value`` misses ``target``: ``"RA 0.743 < 0.880, short by 0.137"`` (``"not computed"`` if missing)."""
    name, unit, spec = _METRIC_LABELS[key]
    unit = f" {unit}" if unit else ""
    if value is None or not np.isfinite(value):
        return f"{name} not computed (target {_fmt(target, spec)}{unit})"
    if key == "detection_size_pct":
        return f"{name} {_fmt(value, spec)} > {_fmt(target, spec)}{unit}, over by {_fmt(value - target, spec)}{unit}"
    return f"{name} {_fmt(value, spec)} < {_fmt(target, spec)}{unit}, short by {_fmt(target - value, spec)}{unit}"


def missed_targets(r: dict) -> list[str]:
    """Every missed target of one seed's results, with the amount: ``["crack: RA 0.743 < 0.880, short by 0.137", ...]``."""
    out = []
    for mode, c in r["cases"].items():
        for k, t in c.get("targets", {}).items():
            if not t["met"]:
                out.append(f"{mode}: {_shortfall(k, t['target'], c.get(k))}")
    acc, target = r.get("classification_accuracy"), r.get("classification_target", CLASSIFICATION_TARGET)
    if acc is None or not acc >= target:
        out.append(f"classification accuracy {_fmt(acc, '.3f')} < {target}")
    healthy = (r.get("false_alarms_per_1000fh", {}).get("groups") or {}).get("healthy_fleet")
    if healthy is not None and (healthy.get("per_1000fh") or 0.0) > 0.0:
        out.append(f"false alarms on the healthy fleet {_fmt(healthy['per_1000fh'], '.2f')} per 1000 FH > 0")
    return out


def _fa_groups(fa: dict) -> str:
    """`` (healthy fleet x over h FH; ...)`` from the per-group false alarms, empty without them."""
    groups = fa.get("groups")
    if not groups:
        return ""
    parts = [f"{g.replace('_', ' ')} {_fmt(v['per_1000fh'], '.2f')} over {_fmt(v['monitored_fh'], '.0f')} FH"
             for g, v in groups.items()]
    return " (" + "; ".join(parts) + ")"


def results_markdown(r: dict) -> str:
    """The results table (paper Table of §11) as Markdown, with the target and whether it is met."""
    lines = [f"# Results — {r['config']} (config {r['config_hash']}, seed {r['seed']})", "",
             "| case | indicator | detected | detection size % crit. (target ≤) | delay FH | PH FH (target ≥) | "
             "RA (target ≥) | CRA (target ≥) |", "|---|---|---|---|---|---|---|---|"]
    for mode, c in r["cases"].items():
        t = c["targets"]

        def cell(k, spec):
            if k not in t:
                return _fmt(c.get(k), spec)
            mark = "✓" if t[k]["met"] else "✗"
            return f"{_fmt(c.get(k), spec)} ({_fmt(t[k]['target'], spec)}) {mark}"

        lines.append(f"| {mode} | {c['feature']} [{c['feature_unit']}] | {c['detected']} | "
                     f"{cell('detection_size_pct', '.1f')} | {_fmt(c['detection_delay_fh'], '.0f')} | "
                     f"{cell('ph_fh', '.0f')} | {cell('ra_mean', '.3f')} | {cell('cra', '.3f')} |")
    missed = missed_targets(r)
    lines += ["", "Targets missed (the paper's figures are the floor): " + ("; ".join(missed) + "." if missed else "none.")]
    models = [f"{mode}: {', '.join(c.get('degradation') or ['none'])}" for mode, c in r["cases"].items()]
    lines += ["", "Degradation model (trend: symbolic regression + RLS; jump: compound Poisson, "
              "docs/design.md): " + "; ".join(models) + "."]
    own = [f"{mode}: " + ", ".join(f"{k} = {v}" for k, v in c["prognosis_settings"].items())
           for mode, c in r["cases"].items() if c.get("prognosis_settings")]
    if own:
        lines += ["", "Prognosis settings other than the defaults ([phm.prognosis]): " + "; ".join(own) + "."]
    variants = next((c["prognosis"]["variants"] for c in r["cases"].values()
                     if isinstance(c.get("prognosis"), dict) and c["prognosis"].get("variants")), None)
    if variants is not None:
        ra, ph, al = variants["ra"], variants["ph"], variants["alpha_lambda"]
        lines += ["", f"Prognostic metrics (Saxena et al. 2010, docs/metrics.md): RA and CRA on the {ra['point']} "
                  f"of the predicted RUL distribution, averaged {ra['mean']}; PH with α = {ph['alpha']:g} "
                  f"({ph['variant'].replace('_', ' ')}), β = {ph['beta']:g}; α-λ with α = {al['alpha']:g}."]
    fa = r["false_alarms_per_1000fh"]
    lines += ["", f"False alarms per 1000 FH (target 0 on the healthy fleet): total {_fmt(fa['total'], '.2f')}; " +
              ", ".join(f"{k} {_fmt(v, '.2f')}" for k, v in fa["per_technique"].items()) +
              f" over {_fmt(fa['monitored_fh'], '.0f')} healthy FH{_fa_groups(fa)}.",
              "", f"Classification accuracy (leave one aircraft out): {_fmt(r['classification_accuracy'], '.3f')} "
              f"(target ≥ {r['classification_target']}).", ""]
    if r.get("confusion_matrix"):
        lines += ["Confusion matrix (rows true, columns predicted): " + ", ".join(MODES), ""]
        lines += ["| | " + " | ".join(MODES) + " |", "|---" * (len(MODES) + 1) + "|"]
        for mode, row in zip(MODES, r["confusion_matrix"]):
            lines.append(f"| {mode} | " + " | ".join(str(v) for v in row) + " |")
    if r.get("schedules"):
        lines += ["", _schedule_line(r["schedules"])]
    lines += ["", f"Baseline: {r['n_baseline']} check points per actuator. Wall time {r['wall_s']:.0f} s "
              f"({_campaigns_line(r)}).", ""]
    return "\n".join(lines)
