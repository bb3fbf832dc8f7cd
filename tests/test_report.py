"""The end-to-end run: settings, and `ehsa-jax run` on the quick configuration writing a complete report."""

import json

import numpy as np
import pytest

from ehsa_jax import report as R
from ehsa_jax.config import ConfigError
from ehsa_jax.faults.config import MODES


@pytest.mark.parametrize("table, match", [
    ({"nope": 1}, "unknown key"),
    ({"technique": "voting"}, "phm.technique"),
    ({"n_baseline": 3}, "n_baseline"),
    ({"features": {"corrosion": "gain_m_a"}}, "phm.features"),
    ({"prognosis": {"corrosion": {"n_particles": 100}}}, r"phm.prognosis must map fault modes"),
    ({"prognosis": {"crack": {"particles": 100}}}, r"phm.prognosis.crack: unknown key\(s\) \['particles'\]"),
    ({"prognosis": {"crack": {"alignment": "onset"}}}, r"phm.prognosis.crack: PrognosisConfig: alignment must be one of"),
])
def test_bad_phm_settings_are_refused(table, match):
    with pytest.raises(ConfigError, match=match):
        R.parse_phm(table)


def test_phm_settings_defaults_and_baseline_from_the_onset():
    s = R.parse_phm({"window": 5, "band_persistence": [2, 3], "features": {"crack": "sine_gain_m_a"},
                     "prognosis": {"crack": {"alignment": "end_of_life", "lambdas": [0.5, 0.9]}}})
    assert s.window == 5 and s.band_persistence == (2, 3) and dict(s.features) == {"crack": "sine_gain_m_a"}
    assert s.prognosis_of("crack") == {"alignment": "end_of_life", "lambdas": (0.5, 0.9)}
    assert s.prognosis_of("backlash") == {}
    hash(s)  # settings stay hashable
    cfg, _, phm, digest = R.load_run_config("paper")
    assert R._n_baseline(cfg, phm) == 100 and len(digest) == 16  # onset >= flight 50: 2 check points per flight


def test_markdown_marks_met_and_missed_targets():
    case = dict(feature="sine_gain_m_a", feature_unit="%", detected="3/3", detection_size_pct=12.0,
                detection_delay_fh=40.0, ph_fh=30.0, ra_mean=0.9, cra=0.85)
    case["targets"] = R._check_targets("crack", case)
    assert case["targets"]["detection_size_pct"]["met"] and not case["targets"]["ph_fh"]["met"]
    r = dict(config="x", config_hash="h", seed=1, cases={"crack": case}, n_baseline=100,
             false_alarms_per_1000fh=dict(total=0.0, per_technique={"band": 0.0}, monitored_fh=5000.0),
             classification_accuracy=0.97, classification_target=0.95, confusion_matrix=[[1, 0, 0, 0]] * 4,
             wall_s=1.0, timings=dict(campaigns_wall_s=1.0))
    md = R.results_markdown(r)
    assert "12.0 (15.3) ✓" in md and "30 (44) ✗" in md
    assert "Prognostic metrics" not in md  # no prognosis, no variant line
    from ehsa_jax.prognosis.fleet import PrognosisConfig

    case["prognosis"] = dict(variants=PrognosisConfig().variants())
    md = R.results_markdown(r)
    line = next(ln for ln in md.splitlines() if ln.startswith("Prognostic metrics"))
    assert "on the median of the predicted RUL" in line and "α = 0.1 (from then on)" in line
    assert "Prognosis settings other than the defaults" not in md
    case["prognosis_settings"] = {"alignment": "end_of_life"}
    md = R.results_markdown(r)
    assert "Prognosis settings other than the defaults ([phm.prognosis]): crack: alignment = end_of_life." in md
    assert "Record schedules" not in md
    cfg, _, _, _ = R.load_run_config("paper")
    r["schedules"] = R.record_schedules(cfg)
    assert r["schedules"]["backlash"] == dict(modes=["backlash"], check_every=5, window_every=40, dense_above_pct=100.0,
                                              usage_every=1)
    line = next(ln for ln in R.results_markdown(r).splitlines() if ln.startswith("Record schedules"))
    assert "backlash: checks every 5, windows every 40 flights, the whole life" in line
    r["schedules"]["backlash"]["usage_every"] = 10
    line = next(ln for ln in R.results_markdown(r).splitlines() if ln.startswith("Record schedules"))
    assert "backlash: checks every 5, windows every 40 flights, usage tracks on 2 of every 10 flights, the whole life" in line
    assert "crack: checks every 5, windows every 5 flights, until a fault passes 0.01 % of critical" in line


def _seed_result(seed, ra, det, accuracy=0.97, healthy_fa=0.0):
    case = dict(feature="gain_m_a", feature_unit="%", detected="3/3", detection_size_pct=det,
                detection_delay_fh=40.0, ph_fh=60.0, ra_mean=ra, cra=0.9)
    case["targets"] = R._check_targets("crack", case)
    fa = dict(total=healthy_fa, per_technique={"band": healthy_fa}, monitored_fh=5000.0,
              groups={"healthy_fleet": dict(per_1000fh=healthy_fa, monitored_fh=5000.0)})
    return dict(config="x", config_hash="h", seed=seed, cases={"crack": case}, n_baseline=100,
                false_alarms_per_1000fh=fa, classification_accuracy=accuracy, classification_target=0.95,
                confusion_matrix=None, wall_s=1.0, timings=dict(campaigns_wall_s=1.0))


def test_missed_targets_state_the_amount():
    r = _seed_result(1, ra=0.743, det=16.0, accuracy=0.9, healthy_fa=0.5)
    missed = R.missed_targets(r)
    assert "crack: RA 0.743 < 0.880, short by 0.137" in missed
    assert "crack: detection size 16.0 > 15.3 % crit., over by 0.7 % crit." in missed
    assert "classification accuracy 0.900 < 0.95" in missed
    assert "false alarms on the healthy fleet 0.50 per 1000 FH > 0" in missed
    assert not any("CRA" in m or "PH" in m for m in missed)  # 0.9 >= 0.845, 60 >= 44
    line = next(ln for ln in R.results_markdown(r).splitlines() if ln.startswith("Targets missed"))
    assert line.startswith("Targets missed (the paper's figures are the floor): crack: detection size 16.0 > 15.3")
    assert "; crack: RA 0.743 < 0.880, short by 0.137;" in line
    assert "Targets missed (the paper's figures are the floor): none." in R.results_markdown(_seed_result(2, 0.9, 12.0))


def test_seeds_table_holds_every_seed_the_mean_and_the_seeds_that_meet_each_target():
    runs = {7: _seed_result(7, ra=0.90, det=12.0), 8: _seed_result(8, ra=0.70, det=16.0, healthy_fa=1.0),
            9: _seed_result(9, ra=0.95, det=10.0)}
    md = R.seeds_markdown(R.seeds_summary(runs))
    rows = {tuple(c.strip() for c in ln.split("|")[1:3]): [c.strip() for c in ln.split("|")[3:-1]]
            for ln in md.splitlines() if ln.startswith("| crack") or ln.startswith("| all")}
    assert rows[("crack", "RA")] == ["≥ 0.880", "0.900", "0.700", "0.950", "0.850", "2/3"]
    assert rows[("crack", "detection size [% crit.]")] == ["≤ 15.3", "12.0", "16.0", "10.0", "12.7", "2/3"]
    assert rows[("crack", "CRA")][-1] == "3/3"
    assert rows[("all", "false alarms, healthy fleet [per 1000 FH]")][-1] == "2/3"
    assert rows[("all", "classification accuracy")][-1] == "3/3"
    assert "seeds 7, 8, 9" in md.splitlines()[0]


def test_campaign_wall_times_and_flights_per_part():
    per_campaign = dict(healthy=dict(wall_s=10.0, flights_flown=100, aircraft_flown=10),
                        crack=dict(wall_s=20.0, flights_flown=300, resumed_from=120, aircraft_flown=3))
    parts = R._campaign_walls(per_campaign)
    assert parts == dict(healthy=dict(wall_s=10.0, flights_this_run=100, flights=100, aircraft=10),
                         crack=dict(wall_s=20.0, flights_this_run=180, flights=300, aircraft=3))
    line = R._campaigns_line(dict(timings=dict(campaigns_wall_s=30.0, campaigns=parts)))
    assert line == ("campaigns 30 s (healthy 10 s, 100 flights × 10 aircraft; "
                    "crack 20 s, 180 flights × 3 aircraft flown, 300 held)")
    assert R._campaigns_line(dict(timings=dict(campaigns_wall_s=30.0))) == "campaigns 30 s"


@pytest.mark.slow
def test_run_on_the_quick_config_writes_a_complete_report(tmp_path):
    res = R.run("quick", tmp_path, progress=False)
    rep = tmp_path / "report"
    data = json.loads((rep / "results.json").read_text())
    assert (rep / "results.md").is_file()
    assert set(data["cases"]) == set(MODES)
    for mode, c in data["cases"].items():
        for k in ("detection_size_pct", "detection_delay_fh", "ph_fh", "ra_mean", "cra", "feature", "technique"):
            assert k in c, (mode, k)
    for k in ("false_alarms_per_1000fh", "classification_accuracy", "confusion_matrix", "wall_s", "seed",
              "config_hash"):
        assert k in data
    assert data["seed"] == res["seed"]
    parts = data["timings"]["campaigns"]
    assert set(parts) == {"healthy", *MODES}  # configs/quick.toml: one campaign per mode, named for it
    assert all(c["flights_this_run"] == c["flights"] > 0 and c["wall_s"] > 0 for c in parts.values())
    assert sum(c["wall_s"] for c in parts.values()) <= data["timings"]["campaigns_wall_s"] * 1.001
    for f in data["figures"]:
        assert (rep / f).is_file()
    assert any(f.startswith("trend_") for f in data["figures"])
    # a second run reuses the finished campaigns and gives the same table
    again = R.run("quick", tmp_path, progress=False, figures=False)
    assert again["cases"]["crack"]["detection_size_pct"] == res["cases"]["crack"]["detection_size_pct"]
    assert again["timings"]["campaigns_wall_s"] < res["timings"]["campaigns_wall_s"]


def _fa_series(campaign, mode, onset_point, flags):
    """A series of 10 points (two per 5-h flight) and its band flags; sizes > 0 from ``onset_point``."""
    from types import SimpleNamespace

    n = 10
    size = np.zeros((n, 4))
    if onset_point is not None and mode >= 0:
        size[onset_point:, mode] = 1.0
    t = np.repeat(np.arange(n // 2) * 5.0, 2)
    onset = t[onset_point] if onset_point is not None else float("nan")
    s = SimpleNamespace(campaign=campaign, t_fh=t, flight=np.repeat(np.arange(n // 2), 2), air_h=np.full(n, 5.0),
                        truth=SimpleNamespace(size_pct=size, mode=mode, t_onset_fh=onset))
    f = np.zeros((3, n), bool)
    f[0, flags] = True
    return s, SimpleNamespace(flags=f, valid=np.ones((3, n), bool))


def test_false_alarms_are_counted_on_healthy_points_per_group():
    # healthy fleet: 2 alarm events (points 1-2 and 6) over 25 FH; a faulty actuator: an alarm before
    # its onset (point 2) and one after (point 8, a detection, not counted) over its 2 pre-onset
    # flights; a sibling: an alarm before its aircraft's onset (point 1, its flights are the healthy
    # campaign's) and one after (point 9) over the 3 flights from onset
    rows = [_fa_series("healthy", -1, None, [1, 2, 6]), _fa_series("crack", 0, 4, [2, 8]),
            _fa_series("crack:sibling", -1, 4, [1, 9])]
    rows[2][0].truth.t_onset_fh = 10.0
    fa = R._false_alarms([r[0] for r in rows], [r[1] for r in rows], ("band", "error_overlap", "distance_overlap"))
    g = fa["groups"]
    assert g["healthy_fleet"]["events"]["band"] == 2 and g["healthy_fleet"]["monitored_fh"] == 25.0
    assert g["before_onset"]["events"]["band"] == 1 and g["before_onset"]["monitored_fh"] == 10.0
    assert g["siblings"]["events"]["band"] == 1 and g["siblings"]["monitored_fh"] == 15.0
    assert fa["events"]["band"] == 4 and fa["monitored_fh"] == 50.0
    assert fa["per_technique"]["band"] == pytest.approx(1000.0 * 4 / 50.0)
    assert g["healthy_fleet"]["per_1000fh"] == pytest.approx(80.0) and fa["per_technique"]["error_overlap"] == 0.0
    assert "healthy fleet 80.00 over 25 FH" in R._fa_groups(fa)
