r"""The end-to-end run and its report: campaigns → the PHM system out of sample → ``results.json``, ``results.md``, figures.

`run(config, out)` (``ehsa-jax run``) does, for one seed:

1. **Campaigns** (`ehsa_jax.fleet.run_campaign`): the healthy fleet and every run-to-failure campaign of
   the configuration, into ``out/fleet`` (a finished campaign whose ``campaign.json`` matches the
   configuration is reused; a different configuration is an error).
2. **Units** (`ehsa_jax.phm.study_units`): every actuator's condition-indicator series, its role
   (healthy, carrier of a fault, healthy sibling of a carrier) and flight log.
3. **The PHM system** of the ``[phm]`` table (`ehsa_jax.phm.build_system`), evaluated out of sample
   (`ehsa_jax.phm.evaluate`: nested leave-one-aircraft-out; every stage fitted on the other
   aircraft; each unit diagnosed from its own measured points, causally); each finished fold is
   kept in ``out/report/folds`` until the report is written, so a run killed here resumes at the
   next fold (`ehsa_jax.phm.fold_store`).
4. **Scores** (`ehsa_jax.phm.score`, `pool`): detection, false alarms, classification and each
   prognoser's RUL predictions against the truth, every unit counted, with 95 % intervals.
5. **Report** in ``out/report/``: ``results.json``, ``results.md`` (each figure against the paper's,
   ✓/✗) and the figures.

`run_seeds` runs several seeds and pools their units into one table (`ehsa_jax.phm.pool`:
intervals by a bootstrap over the units, stratified by seed). `evaluation_seeds` draws fresh
seeds for an evaluation from a master seed, never a development seed (`DEVELOPMENT_SEEDS`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from . import io
from .config import ConfigError, load_toml
from .faults import registry
from .faults.config import MODES

TARGETS: Mapping[str, Mapping[str, float]] = registry.Table(lambda m: dict(m.targets), lambda m: bool(m.targets))
"""The paper's figures (§11.4–11.7), the floor of each case: detection at no more than the size, RA,
CRA and PH at least the value (no PH is given for the jet pipe); each mode's
`ehsa_jax.faults.registry.FaultMode.targets` (live)."""

CLASSIFICATION_TARGET = 0.95

EVENT_DRIVEN: Mapping[str, str] = registry.Table(lambda m: m.event_driven, lambda m: m.event_driven is not None)
"""Cases whose life ends at a memoryless event: RA has no lower bound there (the report says so)."""

DEVELOPMENT_SEEDS: tuple[int, ...] = (20261214, 20261215, 20261216)
"""The seeds every setting of configs/paper.toml and the package's defaults was chosen on
(docs/design.md, "The PHM system"); an evaluation never draws them."""


SEEDS_BARRIER_S = 7 * 24 * 3600.0
"""How long the processes of a spread `run_seeds` wait for the others to finish their seeds [s]."""

FOLDS = "folds"
"""The folder in ``out/report`` where a running report keeps its finished folds (`ehsa_jax.phm.fold_store`)."""


def evaluation_seeds(master: int, k: int) -> list[int]:
    """``k`` fresh seeds for an evaluation, drawn from ``master``: the 31-bit words of
    ``numpy.random.SeedSequence(master)`` in order, development seeds and repeats skipped."""
    if not isinstance(master, int) or master < 0 or not isinstance(k, int) or k < 1:
        raise ValueError(f"evaluation_seeds: master must be an integer >= 0 and k >= 1, got {master!r}, {k!r}")
    out: list[int] = []
    n = k
    while len(out) < k:
        words = np.random.SeedSequence(master).generate_state(n + 8, dtype=np.uint32) % (2**31)
        out = []
        for w in (int(v) for v in words):
            if w not in DEVELOPMENT_SEEDS and w not in out:
                out.append(w)
            if len(out) == k:
                break
        n *= 2
    return out


def load_run_config(path: str | Path):
    """``(campaign config, nominal pair, PHMSettings, config hash)`` from a campaign TOML with ``[phm]``."""
    from .fleet.config import parse_campaign
    from .phm.settings import parse_phm

    path = _resolve(path)
    doc = load_toml(path)
    try:
        phm = parse_phm(doc.pop("phm", None))
        cfg, nominal = parse_campaign(doc, path.resolve().parent)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return cfg, nominal, phm, digest


# --------------------------------------------------------------------------------------------------
# campaigns


def _campaigns(cfg, nominal, out: Path, progress: bool):
    """Run or reuse every campaign; ``(healthy dataset, {campaign name: dataset}, timings)``."""
    from .fleet import run_campaign

    t0 = time.perf_counter()
    res = run_campaign(cfg, nominal, out / "fleet", resume=True, progress=progress)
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


def record_schedules(cfg) -> dict:
    """Which flights of each fault campaign fly their records (`ehsa_jax.fleet.schedule`, "Reduced
    schedule"): ``{name: {modes, check_every, window_every, dense_above_pct, dense_from_onset,
    usage_every}}``. A check every M-th flight spaces the detector's points M flights apart, so a
    detection waits for up to M flights per point of persistence."""
    return {fc.name: dict(modes=list(fc.modes), check_every=int(fc.check_every), window_every=int(fc.window_every),
                          dense_above_pct=float(fc.dense_above_pct), dense_from_onset=bool(fc.dense_from_onset),
                          usage_every=int(fc.usage_every))
            for fc in cfg.faults}


# --------------------------------------------------------------------------------------------------
# one seed


def _study(cfg, nominal, phm, out: Path, progress: bool, log, identity: str | None = None):
    """Campaigns, units and the evaluated PHM system of one seed: ``(study outcome, units, timings)``.

    With an ``identity`` (`report_identity`) every finished fold is kept in ``out/report/folds``
    (`ehsa_jax.phm.fold_store`), so that a report killed midway resumes at its next fold."""
    import jax

    from . import phm as P
    from .phm.fold_store import FoldStore
    from .phm.settings import n_baseline_of

    healthy_ds, fault_ds, timings = _campaigns(cfg, nominal, out, progress)
    nb = n_baseline_of(cfg, phm)
    window = phm.window if phm.window is not None else int(min(20, nb // 2))
    units = P.study_units(healthy_ds, fault_ds, n_min=nb + window)
    modes = tuple(m for m in MODES if any(u.role == "carrier" and u.mode == MODES.index(m) for u in units))
    constants = {m: dict(fc.spec.mode(m).constants) for fc in cfg.faults for m in fc.modes}
    system = P.build_system(phm, modes, nb, constants)
    holdout = tuple(cfg.test_aircraft) if phm.evaluation == "holdout_test" else ()
    log(f"PHM system: {len(units)} units, modes {list(modes)}, baseline {nb} points, detectors "
        f"{[d.name for d in system.detectors]} (diagnosis by {system.technique}), prognosers {list(system.prognoser_names)}, "
        f"evaluation {phm.evaluation}")
    store = None if identity is None else FoldStore(out / "report" / FOLDS, identity)
    study = P.evaluate(system, units, jax.random.key(cfg.seed), holdout=holdout, log=log, store=store)
    return study, units, timings


def report_identity(config_path: Path, seed: int, figures: bool) -> str:
    """What a finished report must match to be reused: the configuration file's bytes, the seed,
    whether it has figures, and the source of the code that computes it (the report, the PHM room
    and the diagnosis and prognosis techniques), so that no change of code or settings reuses a stale
    report."""
    h = hashlib.sha256()
    h.update(Path(config_path).read_bytes())
    h.update(f"seed={int(seed)} figures={bool(figures)}".encode())
    root = Path(__file__).resolve().parent
    for sub in ("report.py", "phm", "diagnostics", "prognosis", "faults/onboard.py"):
        for f in sorted((root / sub).rglob("*.py")) if (root / sub).is_dir() else [root / sub]:
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _resolve(config: str | Path) -> Path:
    path = Path(config)
    if not path.suffix and len(path.parts) == 1 and not path.exists():
        from .config import CONFIG_DIR

        path = CONFIG_DIR / f"{path}.toml"
    return path


def finished_report(path: Path, identity: str, log=print) -> dict | None:
    """The finished report at ``path`` (a seed's ``results.json``) if it was made with ``identity``
    (`report_identity`), else None: a report of another configuration, seed or code, or a file that
    is not a readable report (not UTF-8 JSON, empty, cut short), is computed again and replaced.

    **Raises:** `ConfigError` naming ``path`` when it is a directory: the report could never be
    written there, so the run is refused before it starts."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory, expected the report file results.json (or nothing)")
    if not path.is_file():
        return None
    try:
        prev = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError):
        log(f"run: {path} is not a readable report: computed again")
        return None
    return prev if isinstance(prev, dict) and prev.get("report_identity") == identity else None


def run(config: str | Path = "paper", out: str | Path = "out/run", *, progress: bool = True, seed: int | None = None,
        figures: bool = True, log=print, reuse: bool = True) -> dict:
    """The whole run for one seed (module doc); returns the ``results.json`` dict.

    With ``reuse``, a finished report in ``out/report/results.json`` whose `report_identity` matches
    (same configuration file, seed, figures and code) is returned as it is: a run killed after it
    resumes there; a rerun after any change computes it again (the campaigns are reused by their own
    identity, `ehsa_jax.fleet.run_campaign`)."""
    from . import phm as P

    t_start = time.perf_counter()
    cfg, nominal, phm, digest = load_run_config(config)
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=int(seed))
    out = Path(out)
    identity = report_identity(_resolve(config), cfg.seed, figures)
    done = out / "report" / "results.json"
    prev = finished_report(done, identity, log)
    if reuse and prev is not None:
        log(f"run: {done} is finished with this configuration, seed and code: reused")
        return prev
    out.mkdir(parents=True, exist_ok=True)
    log(f"run: {config} (config {digest}), seed {cfg.seed}, output {out}")
    study, units, timings = _study(cfg, nominal, phm, out, progress, log, identity)
    metrics = phm.metric_config()
    scored = P.score(study, metrics)
    results = dict(config=str(config), config_hash=digest, report_identity=identity, seed=int(cfg.seed),
                   n_baseline=study.system.n_baseline,
                   evaluation=phm.evaluation, test_aircraft=list(cfg.test_aircraft), metric_variants=metrics.variants(),
                   schedules=record_schedules(cfg), folds=_folds_json(study), scores=scored,
                   timings=dict(campaigns_wall_s=timings["campaigns_wall_s"], campaigns=_campaign_walls(timings["campaigns"]),
                                evaluate_s=study.timings["evaluate_s"], stages_s=study.timings["stages"]))
    results["table"] = table(P.pool({cfg.seed: scored}))
    results["test_split"] = table(P.pool({cfg.seed: _only_aircraft(scored, set(cfg.test_aircraft))}))
    rep = out / "report"
    rep.mkdir(parents=True, exist_ok=True)
    if figures:
        from .plots import phm as PL

        t0 = time.perf_counter()
        results["figures"] = PL.report_figures(rep, study, metrics)
        results["timings"]["figures_s"] = time.perf_counter() - t0
    results["wall_s"] = time.perf_counter() - t_start
    io.atomic_write_text(rep / "results.json", json.dumps(_jsonable(results), indent=1))
    io.atomic_write_text(rep / "results.md", results_markdown(results))
    shutil.rmtree(rep / FOLDS, ignore_errors=True)  # the finished report is what is reused now
    log(f"report: {rep / 'results.json'}, {rep / 'results.md'} ({results['wall_s']:.0f} s)")
    return results


def run_seeds(config: str | Path, out: str | Path, seeds: Sequence[int], *, progress: bool = True, figures: bool = True,
              kind: str = "development", log=print, processes: bool = False) -> dict | None:
    """`run` for each seed into ``out/seed_<s>/``, then the table of all their units pooled
    (`ehsa_jax.phm.pool`) in ``out/report/``: ``results.json`` and ``results.md``. ``kind``:
    "development" or "evaluation" (an evaluation refuses the `DEVELOPMENT_SEEDS`). ``processes``:
    spread the seeds over the processes of JAX's multi-process runtime (`ehsa_jax.distributed`):
    seed j on process j mod N, each process alone on its own devices; after a barrier process 0
    pools every seed's ``out/seed_<s>/report/results.json`` and the other processes return None."""
    import contextlib

    import jax

    from . import distributed as DIST
    from . import phm as P

    seeds = [int(s) for s in seeds]
    if kind == "evaluation" and set(seeds) & set(DEVELOPMENT_SEEDS):
        raise ValueError(f"an evaluation must not use the development seeds {sorted(set(seeds) & set(DEVELOPMENT_SEEDS))}")
    out = Path(out)
    spread = processes and jax.process_count() > 1
    runs = {}
    with DIST.independent() if spread else contextlib.nullcontext():
        for s in DIST.share(seeds) if spread else seeds:
            runs[s] = run(config, out / f"seed_{s}", progress=progress, seed=s, figures=figures, log=log)
            # every compiled function holds mapped code pages; a process that runs several seeds
            # would otherwise approach the kernel's limit on memory maps (LLVM then fails to compile)
            jax.clear_caches()
    if spread:
        DIST.barrier("the seeds of run_seeds", timeout_s=SEEDS_BARRIER_S)
        if jax.process_index() != 0:
            return None
        runs = {s: io.read_json(out / f"seed_{s}" / "report" / "results.json") for s in seeds}
    first = runs[seeds[0]]
    pooled = P.pool({s: r["scores"] for s, r in runs.items()})
    summary = dict(config=first["config"], config_hash=first["config_hash"], seeds=seeds, kind=kind,
                   evaluation=first["evaluation"], table=table(pooled),
                   by_seed={s: dict(table=r["table"], timings=r["timings"], wall_s=r["wall_s"]) for s, r in runs.items()},
                   wall_s=float(sum(r["wall_s"] for r in runs.values())))
    rep = out / "report"
    rep.mkdir(parents=True, exist_ok=True)
    io.atomic_write_text(rep / "results.json", json.dumps(_jsonable(summary), indent=1))
    io.atomic_write_text(rep / "results.md", seeds_markdown(summary))
    log(f"report over seeds {seeds}: {rep / 'results.json'}")
    return summary


def _only_aircraft(scored: dict, aircraft: set) -> dict:
    """A `score` result restricted to the units of ``aircraft`` (the dataset's test split)."""
    out = dict(scored)
    out["detection"] = {t: [r for r in rows if r["aircraft"] in aircraft] for t, rows in scored["detection"].items()}
    out["false_alarms"] = [r for r in scored["false_alarms"] if r["aircraft"] in aircraft]
    out["prognosis"] = [r for r in scored["prognosis"] if r["aircraft"] in aircraft]
    cls = scored["classification"]
    out["classification"] = dict(cls, units=[u for u in cls["units"] if u["aircraft"] in aircraft],
                                 y_true=[], y_pred=[])
    return out


def _folds_json(study) -> list[dict]:
    return [dict(name=f.name, evaluated=list(f.evaluated), training=list(f.training), chosen=f.chosen,
                 directions=f.directions, train_rows=f.train_rows, timings=f.timings,
                 tables={m: [{k: v for k, v in r.items() if k in ("feature", "rank", "fitness", "unit")} for r in rows]
                         for m, rows in f.tables.items()}) for f in study.folds]


# --------------------------------------------------------------------------------------------------
# the table


def table(pooled: dict) -> dict:
    """The results table from `ehsa_jax.phm.pool`: per case the detection (technique of the diagnosis)
    and each prognoser's PH, RA, CRA, coverages and CRPS, each ``{mean, ci95, n_units}``, the
    targets of the first prognoser; false alarms; classification."""
    tech = pooled["technique"]
    det = pooled["detection"][tech]
    prog = pooled["prognosis"]
    primary = pooled["prognosers"][0] if pooled["prognosers"] else None
    cases = {}
    for mode in [m for m in MODES if m in det or any(m in v for v in prog.values())]:
        d = det.get(mode, {})
        c = dict(n_units=d.get("n_units", 0), detected=d.get("detected", 0), share_detected=d.get("share_detected"),
                 false_before_onset=d.get("false_before_onset", 0), indicators=d.get("indicators", []),
                 detection_size_pct=d.get("detection_size_pct"), detection_size_pct_all=d.get("detection_size_pct_all"),
                 detection_delay_fh=d.get("detection_delay_fh"),
                 detection_size_pct_by_technique={t: pooled["detection"][t].get(mode, {}).get("detection_size_pct")
                                                  for t in pooled["techniques"]},
                 prognosis={p: prog[p].get(mode) for p in prog})
        if primary is not None and prog.get(primary, {}).get(mode):
            for k in ("ph_fh", "ra_mean", "cra"):
                c[k] = prog[primary][mode].get(k)
        c["targets"] = check_targets(mode, c)
        cases[mode] = c
    return dict(seeds=pooled["seeds"], technique=tech, prognosers=pooled["prognosers"], primary_prognoser=primary,
                cases=cases, prognosis_differences=pooled.get("prognosis_differences", {}), false_alarms=pooled["false_alarms"], classification=pooled["classification"])


def check_targets(mode: str, c: dict) -> dict:
    """Each of the paper's figures of a case (`TARGETS`) against the case's mean."""
    out = {}
    for k, v in TARGETS.get(mode, {}).items():
        got = (c.get(k) or {}).get("mean")
        ok = got is not None and np.isfinite(got) and ((got <= v) if k == "detection_size_pct" else (got >= v))
        out[k] = dict(target=v, value=got, met=bool(ok))
    return out


def _jsonable(x: Any):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def _fmt(v, spec=".1f"):
    return "—" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


_METRIC_LABELS = {"detection_size_pct": ("detection size", "% crit.", ".1f"), "ph_fh": ("PH", "FH", ".0f"),
                  "ra_mean": ("RA", "", ".3f"), "cra": ("CRA", "", ".3f")}


def _cell(s: dict | None, spec: str) -> str:
    """``mean [lo, hi] (n)`` of a `ehsa_jax.phm.scores` summary."""
    if not s or s.get("mean") is None:
        return "—"
    ci = s.get("ci95")
    band = f" [{_fmt(ci[0], spec)}, {_fmt(ci[1], spec)}]" if ci else ""
    return f"{_fmt(s['mean'], spec)}{band} ({s['n_units']})"


def _shortfall(key: str, target: float, value) -> str:
    """How far ``value`` misses ``target``: ``"RA 0.743 < 0.880, short by 0.137"`` (``"not computed"`` if missing)."""
    name, unit, spec = _METRIC_LABELS[key]
    unit = f" {unit}" if unit else ""
    if value is None or not np.isfinite(value):
        return f"{name} not computed (target {_fmt(target, spec)}{unit})"
    if key == "detection_size_pct":
        return f"{name} {_fmt(value, spec)} > {_fmt(target, spec)}{unit}, over by {_fmt(value - target, spec)}{unit}"
    return f"{name} {_fmt(value, spec)} < {_fmt(target, spec)}{unit}, short by {_fmt(target - value, spec)}{unit}"


def missed_targets(t: dict) -> list[str]:
    """Every missed target of a table (`table`), with the amount: ``["crack: RA 0.743 < 0.880, short by 0.137", ...]``."""
    out = []
    for mode, c in t["cases"].items():
        for k, tg in c.get("targets", {}).items():
            if not tg["met"]:
                out.append(f"{mode}: {_shortfall(k, tg['target'], tg['value'])}")
    acc = t["classification"].get("accuracy_points")
    if acc is None or not acc >= CLASSIFICATION_TARGET:
        out.append(f"classification accuracy {_fmt(acc, '.3f')} < {CLASSIFICATION_TARGET}")
    return out


def table_markdown(t: dict, title: str) -> list[str]:
    """The table (`table`) as Markdown lines: the cases, then every prognoser, false alarms, classification."""
    primary = t.get("primary_prognoser")
    lines = [f"# {title}", "", f"Each figure: the mean over the units, its 95 % interval (bootstrap over the units"
             f"{', stratified by seed' if len(t['seeds']) > 1 else ''}) and the number of units; the target is the "
             f"paper's. Detection by `{t['technique']}`; PH, RA, CRA of the `{primary}` prognoser.", "",
             "| case | indicator(s) | detected | detection size % crit. (≤) | delay FH | PH FH (≥) | RA (≥) | CRA (≥) |",
             "|---|---|---|---|---|---|---|---|"]
    for mode, c in t["cases"].items():
        tg = c["targets"]

        def cell(k, spec):
            s = _cell(c.get(k), spec)
            if k not in tg:
                return s
            return f"{s} ({_fmt(tg[k]['target'], spec)}) {'✓' if tg[k]['met'] else '✗'}"

        lines.append(f"| {mode} | {', '.join(c['indicators'])} | {c['detected']}/{c['n_units']} | "
                     f"{cell('detection_size_pct', '.1f')} | {_cell(c.get('detection_delay_fh'), '.0f')} | "
                     f"{cell('ph_fh', '.0f')} | {cell('ra_mean', '.3f')} | {cell('cra', '.3f')} |")
    missed = missed_targets(t)
    lines += ["", "Targets missed (the paper's figures are the floor): " + ("; ".join(missed) + "." if missed else "none."),
              "", "Every carrier counted: the detection size with an undetected carrier at its size at its end of life: " +
              "; ".join(f"{m} {_cell(c.get('detection_size_pct_all'), '.1f')}" for m, c in t["cases"].items()) + "."]
    lines += ["", "| prognoser | case | scored | PH FH | RA | CRA | 50 % coverage | 90 % coverage | CRPS FH |",
              "|---|---|---|---|---|---|---|---|---|"]
    for mode, c in t["cases"].items():
        for p, pc in (c.get("prognosis") or {}).items():
            if not pc:
                continue
            lines.append(f"| {p} | {mode} | {pc['n_scored']}/{pc['n_units']} | {_cell(pc.get('ph_fh'), '.0f')} | "
                         f"{_cell(pc.get('ra_mean'), '.3f')} | {_cell(pc.get('cra'), '.3f')} | "
                         f"{_cell(pc.get('coverage_50'), '.2f')} | {_cell(pc.get('coverage_90'), '.2f')} | "
                         f"{_cell(pc.get('crps_fh'), '.0f')} |")
    for label, block in (t.get("prognosis_differences") or {}).items():
        lines += ["", f"Paired differences {label}, unit by unit on the same detections (mean, 95 % interval, units; an "
                  "interval that excludes 0 is a difference the units show):", "",
                  "| case | PH FH | RA | CRA | CRPS FH | 50 % coverage | 90 % coverage |", "|---|---|---|---|---|---|---|"]
        for mode, d in block.items():
            lines.append(f"| {mode} | {_cell(d.get('ph_fh'), '+.0f')} | {_cell(d.get('ra_mean'), '+.3f')} | "
                         f"{_cell(d.get('cra'), '+.3f')} | {_cell(d.get('crps_fh'), '+.0f')} | "
                         f"{_cell(d.get('coverage_50'), '+.2f')} | {_cell(d.get('coverage_90'), '+.2f')} |")
    events = [f"{m}: {why}" for m, why in EVENT_DRIVEN.items() if m in t["cases"]]
    if events:
        lines += ["", "Lives that end at a memoryless event: " + "; ".join(events) + "."]
    not_scored = [f"{p}/{m}: " + ", ".join(f"{k} ({v})" for k, v in pc["not_scored"].items())
                  for m, c in t["cases"].items() for p, pc in (c.get("prognosis") or {}).items() if pc and pc["not_scored"]]
    if not_scored:
        lines += ["", "Not scored: " + "; ".join(not_scored) + "."]
    fa = t["false_alarms"]
    tech = t["technique"]
    lines += ["", "False alarms on healthy points (alarm events of the detector, and false diagnoses: healthy units the "
              "system diagnosed with a fault, an alarm the classifier did not clear); rates and one-sided 95 % Poisson "
              "upper bounds per 1000 monitored aircraft-FH:", "",
              "| group | alarm events | rate (upper 95 %) | false diagnoses | rate (upper 95 %) | aircraft-FH | actuator-FH | "
              "operating FH |", "|---|---|---|---|---|---|---|---|"]
    for g, b in list(fa["groups"].items()) + [("total (healthy fleet + siblings)", fa["total"])]:
        lines.append(f"| {g.replace('_', ' ')} | {b['events'][tech]} | {_fmt(b['per_1000_aircraft_fh'][tech], '.2f')} "
                     f"({_fmt(b['upper95_per_1000_aircraft_fh'][tech], '.2f')}) | {b.get('false_diagnoses', 0)} | "
                     f"{_fmt(b.get('false_diagnoses_per_1000_aircraft_fh'), '.2f')} "
                     f"({_fmt(b.get('false_diagnoses_upper95_per_1000_aircraft_fh'), '.2f')}) | "
                     f"{_fmt(b['aircraft_fh'], '.0f')} | {_fmt(b['actuator_fh'], '.0f')} | {_fmt(b['operating_fh'], '.0f')} |")
    causes = [f"{g.replace('_', ' ')}: " + ", ".join(f"{k} {v}" for k, v in sorted(b.get("causes", {}).items()))
              for g, b in fa["groups"].items() if b.get("causes")]
    lines += ["", "The before-onset points are the healthy campaign's flights of the same actuators: left out of the total."
              + (" Alarm events by the indicator farthest from its baseline at the alarm: " + "; ".join(causes) + "."
                 if causes else "")]
    cl = t["classification"]
    lines += ["", f"Classification ({', '.join(cl['classes'])}): accuracy {_fmt(cl['accuracy_points'], '.3f')} over "
              f"{cl['n_points']} points (target ≥ {CLASSIFICATION_TARGET}), {_fmt(cl['accuracy_faulty_points'], '.3f')} on "
              f"the faulty points, balanced {_fmt(cl['balanced_accuracy'], '.3f')}; healthy points called a fault "
              f"{_fmt(cl['healthy_misclassified'], '.4f')}; per unit {_fmt(cl['accuracy_units'], '.3f')} over "
              f"{cl['n_units']} detected carriers; healthy units diagnosed with a fault {cl['false_diagnoses']} of "
              f"{cl['alarmed_healthy_units']} that alarmed. Rule: {cl['rule']}.", "",
              "| true \\ predicted | " + " | ".join(cl["classes"]) + " |", "|---" * (len(cl["classes"]) + 1) + "|"]
    for name, row in zip(cl["classes"], cl["confusion_matrix"]):
        lines.append(f"| {name} | " + " | ".join(str(v) for v in row) + " |")
    return lines


def results_markdown(r: dict) -> str:
    """One seed's ``results.md``: the table, the per-unit indicator choice, the test split, the schedules."""
    lines = table_markdown(r["table"], f"Results — {r['config']} (config {r['config_hash']}, seed {r['seed']}, "
                                       f"evaluation {r['evaluation']})")
    rows = [f"{x['mode']} {x['campaign']}:{x['aircraft']}.{x['actuator']} {x['indicator']}"
            for x in r["scores"]["detection"][r["table"]["technique"]]]
    lines += ["", "Indicator chosen for each carrier by its own fold (the other aircraft): " + "; ".join(rows) + "."]
    ts = r.get("test_split")
    if ts and r.get("test_aircraft"):
        parts = [f"{m}: detection {_cell(c.get('detection_size_pct'), '.1f')}, RA {_cell(c.get('ra_mean'), '.3f')}, "
                 f"CRA {_cell(c.get('cra'), '.3f')}" for m, c in ts["cases"].items()]
        lines += ["", f"The dataset's test split (aircraft {r['test_aircraft']}), "
                  f"{'held out of every fold' if r['evaluation'] == 'holdout_test' else 'each in its own fold'}: "
                  + "; ".join(parts) + "."]
    if r.get("schedules"):
        lines += ["", _schedule_line(r["schedules"])]
    lines += ["", f"Baseline: {r['n_baseline']} check points per actuator. Wall time {r['wall_s']:.0f} s "
              f"({_campaigns_line(r)}; evaluation {r['timings']['evaluate_s']:.0f} s).", ""]
    return "\n".join(lines)


def seeds_markdown(summary: dict) -> str:
    """The pooled table of several seeds (`run_seeds`), then each seed's case means."""
    lines = table_markdown(summary["table"], f"Results over {summary['kind']} seeds "
                                             f"{', '.join(str(s) for s in summary['seeds'])} — {summary['config']} "
                                             f"(config {summary['config_hash']})")
    lines += ["", "| seed | " + " | ".join(f"{m} det. / RA / CRA" for m in summary["table"]["cases"]) + " |",
              "|---" * (len(summary["table"]["cases"]) + 1) + "|"]
    for s, b in summary["by_seed"].items():
        cells = []
        for m in summary["table"]["cases"]:
            c = b["table"]["cases"].get(m, {})
            cells.append(" / ".join(_fmt((c.get(k) or {}).get("mean"), spec) for k, spec in
                                    (("detection_size_pct", ".1f"), ("ra_mean", ".3f"), ("cra", ".3f"))))
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _schedule_line(schedules: dict) -> str:
    parts = []
    for name, sc in schedules.items():
        usage = sc.get("usage_every", 1)
        if sc["check_every"] == 1 and sc["window_every"] == 1 and usage == 1:
            parts.append(f"{name}: every flight")
            continue
        if sc.get("dense_from_onset"):
            where = "until the chunk that holds the earliest onset, then every flight"
        elif sc["dense_above_pct"] >= 100.0:
            where = "the whole life"
        else:
            where = f"until a fault passes {sc['dense_above_pct']:g} % of critical, then every flight"
        tracks = f", usage tracks on 2 of every {usage} flights" if usage > 1 else ""
        parts.append(f"{name}: checks every {sc['check_every']}, windows every {sc['window_every']} flights{tracks}, {where}")
    return "Record schedules (docs/design.md, what a reduced one costs): " + "; ".join(parts) + "."
