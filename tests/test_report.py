"""The end-to-end run: the [phm] settings, evaluation seeds, the results table and `ehsa-jax run` on the quick config."""

import json

import jax
import numpy as np
import pytest

from ehsa_jax import phm as P
from ehsa_jax import report as R
from ehsa_jax.config import ConfigError
from ehsa_jax.faults.config import MODES
from ehsa_jax.phm import evaluation as EV
from ehsa_jax.phm.settings import n_baseline_of


@pytest.mark.parametrize("table, match", [
    ({"nope": 1}, "unknown key"),
    ({"technique": "voting"}, "phm.technique"),
    ({"detectors": ["band", "cusum"]}, "phm.detectors"),
    ({"detectors": ["error_overlap"], "technique": "band"}, r"phm.technique = 'band'; allowed: one of phm.detectors"),
    ({"prognosers": ["oracle"]}, "phm.prognosers"),
    ({"n_baseline": 3}, "n_baseline"),
    ({"class_points": 0}, "class_points"),
    ({"isolate_pairs": "yes"}, r"phm.isolate_pairs = 'yes'; allowed: true or false"),
    ({"evaluation": "in_sample"}, "phm.evaluation"),
    ({"features": {"corrosion": "gain_m_a"}}, "phm.features"),
    ({"features": {"crack": "t_fluid_k"}}, "phm.features"),
    ({"prognosis": {"corrosion": {"n_particles": 100}}}, r"phm.prognosis must map fault modes"),
    ({"prognosis": {"crack": {"particles": 100}}}, r"phm.prognosis.crack: unknown key\(s\) \['particles'\]"),
    ({"prognosis": {"crack": {"alignment": "onset"}}}, r"phm.prognosis.crack: PrognosisConfig: alignment must be one of"),
    ({"metrics": {"alpha": 2.0}}, r"phm.metrics: MetricConfig: alpha must be in \(0, 1\)"),
    ({"metrics": {"gamma": 2.0}}, r"phm.metrics: unknown key"),
])
def test_bad_phm_settings_are_refused(table, match):
    with pytest.raises(ConfigError, match=match):
        P.parse_phm(table)


def test_phm_settings_defaults_and_baseline_from_the_onset():
    s = P.parse_phm({"window": 5, "band_persistence": [2, 3], "features": {"crack": "sine_gain_m_a"},
                     "prognosis": {"crack": {"alignment": "end_of_life", "horizon_factor": 2.0}},
                     "metrics": {"lambdas": [0.5, 0.9]}})
    assert s.window == 5 and s.band_persistence == (2, 3) and dict(s.features) == {"crack": "sine_gain_m_a"}
    assert s.prognosis_of("crack") == {"alignment": "end_of_life", "horizon_factor": 2.0}
    assert s.prognosis_of("backlash") == {} and s.metric_config().lambdas == (0.5, 0.9)
    hash(s)  # settings stay hashable
    cfg, _, phm, digest = R.load_run_config("paper")
    assert n_baseline_of(cfg, phm) == 100 and len(digest) == 16  # onset >= flight 50: 2 check points per flight
    system = P.build_system(phm, ("crack", "backlash"), 100)
    assert [d.name for d in system.detectors] == ["band", "error_overlap", "distance_overlap"]
    assert system.technique == "band" and system.prognoser_names == ("paper", "physics") and system.isolate_pairs
    assert not P.build_system(P.parse_phm({"isolate_pairs": False}), ("crack",), 100).isolate_pairs
    assert system.classifier.classes == ("healthy", "crack", "backlash")


def test_evaluation_seeds_are_fresh_deterministic_and_never_the_development_seeds():
    a = R.evaluation_seeds(2027, 3)
    assert a == R.evaluation_seeds(2027, 3) and a[:2] == R.evaluation_seeds(2027, 2)
    assert len(set(a)) == 3 and not set(a) & set(R.DEVELOPMENT_SEEDS) and all(0 <= s < 2**31 for s in a)
    assert R.evaluation_seeds(2028, 3) != a
    with pytest.raises(ValueError, match="must not use the development seeds"):
        R.run_seeds("quick", "/nonexistent", [20261215], kind="evaluation")


@pytest.fixture(scope="module")
def table():
    from helpers import synthetic_study
    from test_evaluation import _system

    st = EV.evaluate(_system(), synthetic_study(3), jax.random.key(4))
    return R.table(P.pool({7: P.score(st)}))


def test_the_table_gives_every_figure_its_interval_and_units_and_marks_the_targets(table):
    c = table["cases"]["crack"]
    assert c["n_units"] == 3 and c["detected"] == 3 and c["indicators"] == ["sine_gain_m_a"]
    for k in ("detection_size_pct", "ph_fh", "ra_mean", "cra"):
        s = c[k]
        assert s["n_units"] == 3 and s["ci95"][0] <= s["mean"] <= s["ci95"][1], (k, s)
    assert set(c["targets"]) == {"detection_size_pct", "ra_mean", "cra", "ph_fh"}
    md = "\n".join(R.table_markdown(table, "t"))
    row = next(ln for ln in md.splitlines() if ln.startswith("| crack |"))
    det = c["detection_size_pct"]
    assert f"{det['mean']:.1f} [{det['ci95'][0]:.1f}, {det['ci95'][1]:.1f}] (3) (15.3) " in row
    assert ("✓" if det["mean"] <= 15.3 else "✗") in row
    fa = table["false_alarms"]
    assert fa["total"]["aircraft_fh"] > 0 and "upper95_per_1000_aircraft_fh" in fa["total"]
    assert "| total (healthy fleet + siblings) |" in md and "healthy" in table["classification"]["classes"]


def test_missed_targets_state_the_amount():
    def s(v):
        return dict(mean=v, ci95=None, n_units=3)

    case = dict(detection_size_pct=s(16.0), ra_mean=s(0.743), cra=s(0.9), ph_fh=s(60.0))
    case["targets"] = R.check_targets("crack", case)
    t = dict(cases={"crack": case}, classification=dict(accuracy_points=0.9))
    missed = R.missed_targets(t)
    assert "crack: RA 0.743 < 0.880, short by 0.137" in missed
    assert "crack: detection size 16.0 > 15.3 % crit., over by 0.7 % crit." in missed
    assert "classification accuracy 0.900 < 0.95" in missed
    assert not any("CRA" in m or "PH" in m for m in missed)  # 0.9 >= 0.845, 60 >= 44
    case["ra_mean"] = s(None)
    assert "crack: RA not computed (target 0.880)" in R.missed_targets(dict(t, cases={"crack": dict(case, targets=R.check_targets("crack", case))}))


def test_campaign_wall_times_and_flights_per_part():
    per_campaign = dict(healthy=dict(wall_s=10.0, flights_flown=100, aircraft_flown=10),
                        crack=dict(wall_s=20.0, flights_flown=300, resumed_from=120, aircraft_flown=3))
    parts = R._campaign_walls(per_campaign)
    assert parts == dict(healthy=dict(wall_s=10.0, flights_this_run=100, flights=100, aircraft=10),
                         crack=dict(wall_s=20.0, flights_this_run=180, flights=300, aircraft=3))
    line = R._campaigns_line(dict(timings=dict(campaigns_wall_s=30.0, campaigns=parts)))
    assert line == ("campaigns 30 s (healthy 10 s, 100 flights × 10 aircraft; "
                    "crack 20 s, 180 flights × 3 aircraft flown, 300 held)")


def test_record_schedules_of_the_paper_config():
    cfg, _, _, _ = R.load_run_config("paper")
    sc = R.record_schedules(cfg)
    assert sc["backlash"] == dict(modes=["backlash"], check_every=5, window_every=40, dense_above_pct=100.0,
                                  dense_from_onset=False, usage_every=1)
    line = R._schedule_line(sc)
    assert "backlash: checks every 5, windows every 40 flights, the whole life" in line
    assert "crack: checks every 5, windows every 5 flights, until the chunk that holds the earliest onset" in line


@pytest.mark.slow
def test_run_on_the_quick_config_writes_a_complete_report(tmp_path):
    res = R.run("quick", tmp_path, progress=False)
    rep = tmp_path / "report"
    data = json.loads((rep / "results.json").read_text())
    assert (rep / "results.md").is_file()
    assert set(data["table"]["cases"]) == set(MODES)
    for mode, c in data["table"]["cases"].items():
        for k in ("detection_size_pct", "detection_delay_fh", "indicators", "n_units", "prognosis"):
            assert k in c, (mode, k)
        assert c["n_units"] == 3
        for name in ("paper", "physics"):  # both prognosers, on the same detections
            q = c["prognosis"][name]
            assert q["n_units"] == 3 and q["n_scored"] + len(q["not_scored"]) == 3, (mode, name)
            for k in ("ra_mean", "cra", "coverage_50", "coverage_90", "crps_fh") if q["n_scored"] else ():
                assert q[k]["n_units"] == q["n_scored"], (mode, name, k)
    for name in ("paper", "physics"):  # the small study diagnoses most carriers: both prognosers score them
        assert sum(c["prognosis"][name]["n_scored"] for c in data["table"]["cases"].values()) >= 6, name
    assert len(data["folds"]) == 6 and data["evaluation"] == "loao"
    fa = data["table"]["false_alarms"]
    assert set(fa["groups"]) == {"healthy_fleet", "siblings", "before_onset"}
    assert data["table"]["classification"]["classes"][0] == "healthy"
    parts = data["timings"]["campaigns"]
    assert set(parts) == {"healthy", *MODES}  # configs/quick.toml: one campaign per mode, named for it
    for f in data["figures"]:
        assert (rep / f).is_file()
    assert any(f.startswith("trend_") for f in data["figures"])
    # a second run reuses the finished campaigns and gives the same table
    again = R.run("quick", tmp_path, progress=False, figures=False)
    assert again["table"]["cases"]["crack"]["detection_size_pct"] == res["table"]["cases"]["crack"]["detection_size_pct"]
    assert again["timings"]["campaigns_wall_s"] < res["timings"]["campaigns_wall_s"]


@pytest.mark.slow
def test_on_a_finished_small_campaign_no_units_truth_or_future_reaches_its_own_outputs(tmp_path):
    """configs/quick.toml's campaigns: perturbing one carrier's truth leaves everything the system
    produced for it unchanged to the last bit; changing its data after a cut leaves what it produced
    before the cut unchanged; the test split held out sees nothing of itself either."""
    import dataclasses

    from ehsa_jax.phm.units import Unit
    from test_evaluation import _outcome, _same

    cfg, nominal, phm, _ = R.load_run_config("quick")
    study, units, _ = R._study(cfg, nominal, phm, tmp_path, False, lambda s: None)
    system = study.system
    target = next(o for o in study.units if o.unit.role == "carrier" and o.diagnosis is not None)
    u = target.unit
    tr = u.series.truth
    moved = dataclasses.replace(tr, size_pct=tr.size_pct * 0.7, t_onset_fh=tr.t_onset_fh - 1.0, t_eol_fh=tr.t_eol_fh + 3.0)
    other = [Unit(dataclasses.replace(v.series, truth=moved), v.role, v.log) if v.key == u.key else v for v in units]
    key = jax.random.key(cfg.seed)
    _same(target, _outcome(EV.evaluate(system, other, key), u.key))
    cut = target.diagnosis.decided + 2
    x = u.series.x.copy()
    x[cut:] *= 1.1
    later = [Unit(dataclasses.replace(v.series, x=x), v.role, v.log) if v.key == u.key else v for v in units]
    _same(target, _outcome(EV.evaluate(system, later, key), u.key), before=cut)
    held = EV.evaluate(system, units, key, holdout=tuple(cfg.test_aircraft))
    t = next(o for o in held.units if o.unit.aircraft in cfg.test_aircraft and o.unit.role == "carrier")
    tt = t.unit.series.truth
    moved = dataclasses.replace(tt, t_eol_fh=tt.t_eol_fh + 5.0, size_pct=tt.size_pct * 1.3)
    other = [Unit(dataclasses.replace(v.series, truth=moved), v.role, v.log) if v.key == t.unit.key else v for v in units]
    again = EV.evaluate(system, other, key, holdout=tuple(cfg.test_aircraft))
    for o in held.units:
        _same(o, _outcome(again, o.unit.key))
