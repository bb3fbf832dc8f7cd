"""Where the healthy partners' alarms come from: the PHM system's detection run on finished studies
under variants that each remove one suspected cause, with the alarm rates per group and exposure.

For each study folder (an ``ehsa-jax run`` seed folder holding ``fleet/``) the study's units are
diagnosed out of sample exactly as ``ehsa-jax run`` does (nested leave-one-aircraft-out, the
configuration's ``[phm]`` settings) but without prognosers, under each variant:

- ``as configured``: the settings of the configuration file;
- ``no pair isolation``: ``isolate_pairs = false`` (an alarm on the LVDT difference stays on both
  actuators of the pair);
- ``no pair isolation, no condition correction``: also ``correct = false`` (the load and
  temperature correction of the indicators off).

Per variant and group (healthy fleet, siblings, before onset) it gives the detector's alarms, the
aircraft-FH of exposure, the rate per 1000 aircraft-FH with its Poisson 95 % upper bound, the false
diagnoses and each alarm's culprit indicator (with the partner's mode for a sibling), and, per
fault mode, the carriers detected and their mean detection size (% of critical, every carrier
counted: an undetected one at its end-of-life size), and how many carriers have the first variant's
detection and diagnosis (the flight hours of both).

    python experiments/sibling_alarms.py --config paper --study out/run/seed_7 [--study ...] --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

VARIANTS = {
    "as configured": {},
    "no pair isolation": {"isolate_pairs": False},
    "no pair isolation, no condition correction": {"isolate_pairs": False, "correct": False},
}


def _study(config: str, folder: Path):
    """The study's units and settings: ``(units, cfg, phm, n_baseline, seed)``; the seed from a folder
    named ``seed_<s>`` (as ``ehsa-jax run --seeds`` names them), else the configuration's."""
    from ehsa_jax import io
    from ehsa_jax import phm as P
    from ehsa_jax import report as R
    from ehsa_jax.phm.settings import n_baseline_of

    cfg, _, phm, _ = R.load_run_config(config)
    healthy = io.read_dataset(folder / "fleet" / "dataset.h5")
    faults = {fc.name: io.read_dataset(folder / "fleet" / "faults" / fc.name / "dataset.h5") for fc in cfg.faults}
    nb = n_baseline_of(cfg, phm)
    window = phm.window if phm.window is not None else int(min(20, nb // 2))
    name = folder.resolve().name
    seed = int(name[len("seed_"):]) if name.startswith("seed_") and name[5:].isdigit() else cfg.seed
    return P.study_units(healthy, faults, n_min=nb + window), cfg, phm, nb, seed


def run_variant(units, cfg, phm, nb: int, seed: int, changes: dict) -> dict:
    """One variant's scores (`ehsa_jax.phm.scores.score`) of one study, without prognosers."""
    import jax

    from ehsa_jax import phm as P
    from ehsa_jax.faults.config import MODES
    from ehsa_jax.phm import scores as S

    settings = dataclasses.replace(phm, prognosers=(), **changes)
    modes = tuple(m for m in MODES if any(u.role == "carrier" and u.mode == MODES.index(m) for u in units))
    system = P.build_system(settings, modes, nb)
    study = P.evaluate(system, units, jax.random.key(seed))
    return S.score(study)


def summary(pooled: dict) -> dict:
    """The figures of the module doc from a pooled score."""
    fa = pooled["false_alarms"]["groups"]
    tech = pooled["technique"]
    groups = {g: dict(alarms=v["events"][tech], aircraft_fh=v["aircraft_fh"],
                      per_1000_aircraft_fh=v["per_1000_aircraft_fh"][tech],
                      upper95_per_1000_aircraft_fh=v["upper95_per_1000_aircraft_fh"][tech],
                      false_diagnoses=v["false_diagnoses"], causes=v["causes"]) for g, v in fa.items()}
    det = {m: dict(carriers=v["n_units"], detected=v["detected"], size_pct_all=v["detection_size_pct_all"]["mean"],
                   size_pct_all_ci=v["detection_size_pct_all"]["ci95"])
           for m, v in pooled["detection"][tech].items()}
    def fh(x):
        return None if x is None or x != x else float(x)  # NaN (undetected) compares equal as None

    diagnoses = sorted(([r["seed"], r["campaign"], int(r["aircraft"]), int(r["actuator"]), r["diagnosis"],
                         fh(r["diagnosis_fh"]), fh(r["detection_fh"])] for r in pooled["rows"]), key=lambda r: r[:4])
    return dict(groups=groups, detection=det, carriers=diagnoses)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--study", action="append", required=True, type=Path, help="a seed folder holding fleet/")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_compilation_cache_dir", os.path.expanduser("~/.cache/ehsa_jax/jax_cache"))
    from ehsa_jax.phm import scores as S

    per_variant: dict = {v: {} for v in VARIANTS}
    for folder in args.study:
        units, cfg, phm, nb, seed = _study(args.config, folder)
        for name, changes in VARIANTS.items():
            t0 = time.perf_counter()
            per_variant[name][seed] = run_variant(units, cfg, phm, nb, seed, changes)
            print(f"# {folder}: {name} ({time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.2f})",
                  file=sys.stderr, flush=True)
    out = {}
    for name, s in per_variant.items():
        pooled = S.pool(s)
        pooled["rows"] = [dict(r, seed=k) for k in s for r in s[k]["detection"][pooled["technique"]]]
        out[name] = dict(seeds=list(s), **summary(pooled))
    for name, r in out.items():
        print(json.dumps(dict(variant=name, **r)))
    print(f"\n{'variant':46s} {'group':13s} {'alarms':>6s} {'aircraft-FH':>11s} {'per 1000 FH':>11s} {'upper 95%':>9s}")
    for name, r in out.items():
        for g, v in r["groups"].items():
            print(f"{name:46s} {g:13s} {v['alarms']:6d} {v['aircraft_fh']:11.0f} {v['per_1000_aircraft_fh'] or 0:11.2f} "
                  f"{v['upper95_per_1000_aircraft_fh']:9.2f}")
        same = sum(a == b for a, b in zip(r["carriers"], out[next(iter(out))]["carriers"]))
        print(f"  carriers with the first variant's detection and diagnosis: {same} of {len(r['carriers'])}")
        print("  detection (band, every carrier, % crit.): " + ", ".join(
            f"{m} {d['detected']}/{d['carriers']} {d['size_pct_all']:.1f}" for m, d in r["detection"].items()))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
