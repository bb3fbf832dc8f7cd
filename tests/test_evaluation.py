"""The PHM system out of sample (ehsa_jax.phm.evaluation): no unit's truth or future reaches its own
diagnosis or prognosis, held-out aircraft train nothing, and new stages plug in through the public API."""

import dataclasses
import json
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import phm as P
from ehsa_jax.diagnostics import classifier as CL
from ehsa_jax.diagnostics import detection as DET
from ehsa_jax.phm import evaluation as EV
from ehsa_jax.phm.fold_store import FoldStore, units_digest
from ehsa_jax.phm.units import Unit
from helpers import synthetic_study

MODES = ("crack", "jet_pipe")
NB = 20
FAST_CHAIN = P.PaperChain(P.PrognosisConfig(n_particles=64, sr_max_size=3, sr_max_core_size=3, sr_n_restarts=2,
                                             sr_n_iter=20, pred_substeps=1, degradation="trend"))


def _system(**kw):
    dcfg = DET.DetectionConfig(n_baseline=NB, window=6)
    base = dict(modes=MODES, n_baseline=NB, selector=P.FitnessSelector(),
                detectors=(P.BandDetector(dcfg), P.ErrorOverlapDetector(dcfg)), technique="band",
                classifier=P.EvidenceMLP(modes=MODES, config=CL.TrainConfig(width=4, n_outer=3, n_inner=60)),
                prognosers=(("paper", tuple((m, FAST_CHAIN) for m in MODES)),), class_points=2)
    base.update(kw)
    return EV.PHMSystem(**base)


@pytest.fixture(scope="module")
def study():
    units = synthetic_study(0)
    return units, EV.evaluate(_system(), units, jax.random.key(1))


def _outcome(st, key):
    return next(o for o in st.units if o.unit.key == key)


def _same(a, b, before=None):
    """The system's outputs of one unit are equal to the last bit (up to point ``before``)."""
    n = slice(None) if before is None else slice(0, before)
    for t in a.flags:
        np.testing.assert_array_equal(a.flags[t][n], b.flags[t][n])
    np.testing.assert_array_equal(a.proba[n], b.proba[n])
    assert a.indicators == b.indicators and a.monitored == b.monitored
    if before is None:
        assert a.first == b.first and a.diagnosis == b.diagnosis
    assert set(a.forecasts) == set(b.forecasts)
    for p in a.forecasts:
        fa, fb = a.forecasts[p], b.forecasts[p]
        keep = slice(None) if before is None else fa.times < a.unit.series.t_fh[before]
        np.testing.assert_array_equal(fa.times[keep], fb.times[keep])
        np.testing.assert_array_equal(fa.samples[keep], fb.samples[keep])
        np.testing.assert_array_equal(fa.weights[keep], fb.weights[keep])


def test_every_carrier_is_diagnosed_and_predicted_out_of_sample(study):
    units, st = study
    assert [f.name for f in st.folds] == [f"aircraft {a}" for a in range(1, 7)]
    for f in st.folds:
        assert set(f.training) == set(range(1, 7)) - set(f.evaluated)
        assert f.chosen == {"crack": "sine_gain_m_a", "jet_pipe": "nb_i_a"}
    carriers = [o for o in st.units if o.unit.role == "carrier"]
    assert len(carriers) == 6
    for o in carriers:
        assert o.fold == f"aircraft {o.unit.aircraft}"
        mode = ("crack", "demagnetization", "jet_pipe", "backlash")[o.unit.mode]
        assert o.diagnosis is not None and o.diagnosis.mode == mode, (o.unit.key, o.diagnosis)
        fc = o.forecasts["paper"]
        assert fc.times[0] >= o.unit.series.t_fh[o.diagnosis.decided]
    sc = P.pool({0: P.score(st)})
    for mode in MODES:
        assert sc["detection"]["band"][mode]["n_units"] == 3 and sc["detection"]["band"][mode]["detected"] == 3
        case = sc["prognosis"]["paper"][mode]
        assert case["n_scored"] == 3 and case["ra_mean"]["mean"] > 0.0
    assert sc["classification"]["accuracy_units"] == 1.0


def test_a_units_truth_never_reaches_its_own_diagnosis_or_prognosis(study):
    """Perturb one carrier's truth (sizes, onset, end of life): its own outputs are unchanged to the
    last bit, while its scores change."""
    units, st = study
    target = next(u for u in units if u.role == "carrier" and u.aircraft == 2)
    tr = target.series.truth
    moved = dataclasses.replace(tr, size_pct=tr.size_pct * 0.5, t_onset_fh=tr.t_onset_fh + 20.0, t_eol_fh=tr.t_eol_fh + 50.0)
    other = [Unit(dataclasses.replace(u.series, truth=moved), u.role, u.log) if u is target else u for u in units]
    st2 = EV.evaluate(_system(), other, jax.random.key(1))
    _same(_outcome(st, target.key), _outcome(st2, target.key))
    r1 = [r for r in P.score(st)["detection"]["band"] if r["aircraft"] == 2 and r["mode"] == "crack"][0]
    r2 = [r for r in P.score(st2)["detection"]["band"] if r["aircraft"] == 2 and r["mode"] == "crack"][0]
    assert r1["detection_size_pct"] != r2["detection_size_pct"]


def test_a_units_recorded_future_never_changes_what_was_produced_before(study):
    """Change one carrier's recorded points after a cut: its indicator choice, alarms, class
    probabilities and every prediction made before the cut are unchanged to the last bit."""
    units, st = study
    target = next(u for u in units if u.role == "carrier" and u.aircraft == 5)
    ref = _outcome(st, target.key)
    cut = ref.diagnosis.decided + 6
    s = target.series
    x = s.x.copy()
    x[cut:] = x[cut:] * 1.05 + 1e-4
    other = [Unit(dataclasses.replace(s, x=x), u.role, u.log) if u is target else u for u in units]
    got = _outcome(EV.evaluate(_system(), other, jax.random.key(1)), target.key)
    _same(ref, got, before=cut)
    assert got.diagnosis == ref.diagnosis  # decided before the cut
    assert not np.array_equal(got.proba[cut:], ref.proba[cut:])


def test_a_report_killed_between_folds_resumes_at_the_next_fold_with_the_same_outcome(study, tmp_path):
    """Folds kept in a `FoldStore` are read back, a missing one computed: every unit's outputs and
    the scores equal an evaluation run in one go, to the last bit; a store of other units or
    another identity is never read."""
    units, st = study
    store = FoldStore(tmp_path / "folds", "identity-a")
    digest = units_digest(units)
    for i, rec in enumerate(st.folds):
        store.save(i, digest, rec, [o for o in st.units if o.fold == rec.name])
    (tmp_path / "folds" / "fold_3.pkl").unlink()  # killed while the fourth fold was computed
    lines = []
    resumed = EV.evaluate(_system(), units, jax.random.key(1), store=store, log=lines.append)
    assert sum("finished before" in s for s in lines) == 5 and "finished before" not in lines[3], lines
    assert (tmp_path / "folds" / "fold_3.pkl").is_file()
    for o in st.units:
        _same(o, _outcome(resumed, o.unit.key))
    assert json.dumps(P.score(resumed), sort_keys=True, default=str) == json.dumps(P.score(st), sort_keys=True, default=str)
    f = st.folds[0]
    assert store.load(0, digest, f.name, f.evaluated, f.training, units) is not None
    assert FoldStore(tmp_path / "folds", "identity-b").load(0, digest, f.name, f.evaluated, f.training, units) is None
    assert store.load(0, units_digest(units[1:]), f.name, f.evaluated, f.training, units) is None
    (tmp_path / "folds" / "fold_0.pkl").write_bytes(b"not a pickle")
    assert store.load(0, digest, f.name, f.evaluated, f.training, units) is None


def test_held_out_aircraft_train_nothing_and_see_nothing_of_themselves():
    """With aircraft 3 and 6 held out, they are evaluated in one fold trained on the others: changing
    their data changes no other aircraft's outputs, and their truth none of their own."""
    units = synthetic_study(1)
    st = EV.evaluate(_system(), units, jax.random.key(2), holdout=(3, 6))
    assert [f.name for f in st.folds][-1] == "held out [3, 6]"
    assert all(3 not in f.training and 6 not in f.training for f in st.folds)

    def perturbed(a, what):
        out = []
        for u in units:
            if u.aircraft == a and u.role == "carrier":
                s = u.series
                if what == "data":
                    s = dataclasses.replace(s, x=s.x * 1.01)
                else:
                    s = dataclasses.replace(s, truth=dataclasses.replace(s.truth, t_eol_fh=s.truth.t_eol_fh + 30.0,
                                                                           size_pct=2.0 * s.truth.size_pct))
                u = Unit(s, u.role, u.log)
            out.append(u)
        return out

    data = EV.evaluate(_system(), perturbed(6, "data"), jax.random.key(2), holdout=(3, 6))
    for o in st.units:
        if o.unit.aircraft not in (3, 6):
            _same(o, _outcome(data, o.unit.key))
    truth = EV.evaluate(_system(), perturbed(3, "truth"), jax.random.key(2), holdout=(3, 6))
    for o in st.units:
        _same(o, _outcome(truth, o.unit.key))


class _ToyCusum(P.AbstractDetector):
    """A one-sided CUSUM on the largest standardised deviation (a detector written from outside)."""

    nb: int = eqx.field(static=True, default=NB)
    drift: float = eqx.field(static=True, default=1.0)
    limit: float = eqx.field(static=True, default=12.0)
    name: ClassVar[str] = "toy_cusum"

    @property
    def n_baseline(self):
        return self.nb

    @property
    def persistence(self):
        return (1, 1)

    def fit(self, baseline):
        return jnp.mean(baseline, axis=0), jnp.std(baseline, axis=0, ddof=1)

    def exceed(self, state, x):
        mean, sd = state
        z = jnp.max(jnp.abs(x - mean[None, :]) / sd[None, :], axis=1)
        valid = jnp.arange(x.shape[0]) >= self.nb

        def step(c, inp):
            zi, v = inp
            c = jnp.where(v, jnp.maximum(0.0, c + zi - self.drift), 0.0)
            return c, c

        _, s = jax.lax.scan(step, jnp.zeros((), x.dtype), (z, valid))
        return s, s > self.limit, valid


class _ToyLinear(P.AbstractPrognoser):
    """Straight-line extrapolation of the last points to the training lives' median failure level."""

    points: int = eqx.field(static=True, default=6)
    name: ClassVar[str] = "toy_linear"

    def fit(self, key, lives):
        del key
        return float(np.median([tr.y[-1] for tr in lives]))

    def predict(self, key, fitted, stream):
        rows = np.flatnonzero(stream.t_fh >= stream.t_detect_fh)
        out = []
        for k in rows:
            lo = max(0, k - self.points + 1)
            t, y = stream.t_fh[lo:k + 1], stream.y[lo:k + 1]
            slope = np.polyfit(t, y, 1)[0] if t.size > 1 else 0.0
            out.append(max((fitted - y[-1]) / slope, 0.0) if slope > 0 else 1e4)
        r = np.asarray(out, float)[:, None]
        n = rows.size
        return P.RULForecast(unit=stream.unit, t_detect=stream.t_detect_fh, description="linear", times=stream.t_fh[rows],
                             y=stream.y[rows], x_mean=stream.y[rows], samples=r, weights=np.ones_like(r), mean=r[:, 0],
                             median=r[:, 0], lower=r[:, 0], upper=r[:, 0], censored=np.zeros(n), theta=np.zeros((n, 1)),
                             hazard=(fitted, fitted), sigma_y=0.0)


def test_a_detector_and_a_prognoser_written_outside_are_scored_by_the_same_evaluation():
    P.register_detector(_ToyCusum)
    P.register_prognoser(_ToyLinear)
    assert P.DETECTORS["toy_cusum"] is _ToyCusum and P.PROGNOSERS["toy_linear"] is _ToyLinear
    with pytest.raises(ValueError, match="already registered"):
        P.register_detector(type("Other", (_ToyCusum,), {"name": "toy_cusum"}))
    units = synthetic_study(2)
    system = _system(detectors=_system().detectors + (_ToyCusum(),),
                     prognosers=_system().prognosers + (("toy_linear", tuple((m, _ToyLinear()) for m in MODES)),))
    sc = P.pool({0: P.score(EV.evaluate(system, units, jax.random.key(3)))})
    assert set(sc["techniques"]) == {"band", "error_overlap", "toy_cusum"}
    assert sc["detection"]["toy_cusum"]["crack"]["detected"] == 3
    assert "toy_cusum" in sc["false_alarms"]["total"]["events"]
    for mode in MODES:
        case = sc["prognosis"]["toy_linear"][mode]
        assert case["n_scored"] == 3 and np.isfinite(case["ra_mean"]["mean"])
        assert np.isfinite(sc["prognosis"]["paper"][mode]["cra"]["mean"])


def test_the_system_refuses_inconsistent_stages():
    with pytest.raises(ValueError, match="technique 'cusum' is none of the detectors"):
        _system(technique="cusum")
    with pytest.raises(ValueError, match="classifier's classes"):
        _system(classifier=P.EvidenceMLP(modes=("crack",)))
    with pytest.raises(ValueError, match="prognosers for modes"):
        _system(prognosers=(("paper", (("backlash", FAST_CHAIN),)),))


def test_diagnosis_waits_for_a_held_alarm_the_classifier_calls_a_fault():
    flags = np.array([0, 1, 1, 0, 1, 1, 1, 1, 1, 0], bool)
    proba = np.tile([0.9, 0.1, 0.0], (10, 1))
    proba[6:] = [0.1, 0.2, 0.7]
    d = EV.diagnose(flags, proba, ("crack", "jet_pipe"), 2)
    # the first held alarm (points 1-2) is called healthy; the second holds from point 4, and the
    # mean of points 6-7 names the jet pipe: decided at 7, from the alarm of point 4
    assert d == EV.Diagnosis(alarm=4, decided=7, mode="jet_pipe")
    assert EV.diagnose(flags, np.tile([0.9, 0.1, 0.0], (10, 1)), ("crack", "jet_pipe"), 2) is None
