"""Isolation within a pair (ehsa_jax.phm.isolation): an alarm on the LVDT difference goes to the actuator
that deviates more, its partner's is cleared, nothing else is touched."""

import dataclasses

import jax
import numpy as np
import pytest

from ehsa_jax import phm as P
from ehsa_jax.diagnostics import classifier as CL
from ehsa_jax.diagnostics import detection as DET
from ehsa_jax.diagnostics import indicators as IND
from ehsa_jax.phm import evaluation as EV
from ehsa_jax.phm.isolation import attribute, deviations, partners
from ehsa_jax.phm.selectors import FixedSelector
from ehsa_jax.phm.units import Unit

PAIR = np.array([False, True])  # monitored: an own indicator, then a pair indicator
NB0 = 4


def _pair(own_rise, partner_rise, own_other=None):
    """Baselines of 4 points (own indicator ±1, pair indicator ±1 about 10), then the given points."""
    base = np.array([[0.0, 9.0], [2.0, 11.0], [0.0, 9.0], [2.0, 11.0]])
    sd = np.std([9.0, 11.0, 9.0, 11.0], ddof=1)

    def after(rise, other):
        other = np.zeros(len(rise)) if other is None else np.asarray(other, float)
        return np.stack([1.0 + other * sd, 10.0 + np.asarray(rise, float) * sd], axis=1)

    return np.concatenate([base, after(own_rise, own_other)]), np.concatenate([base, after(partner_rise, None)])


def test_a_pair_indicators_rise_goes_to_the_actuator_that_deviates_more():
    own, partner = _pair([5.0, 5.0, -5.0, 5.0], [9.0, 5.0, 1.0, -9.0])
    flight = np.arange(8) // 2
    got = attribute(own, flight, partner, flight, PAIR, NB0)
    # the partner deviates more at points 4 and 7 (either sign): the unit reads its baseline mean there;
    # as much at point 5 and less at 6: kept
    np.testing.assert_allclose(got[:, 1], [9.0, 11.0, 9.0, 11.0, 10.0, own[5, 1], own[6, 1], 10.0])
    np.testing.assert_array_equal(got[:, 0], own[:, 0])  # the own indicator is never touched
    # and the partner, seen from its side, keeps what the unit gave away (point 5 is a tie: both keep it)
    back = attribute(partner, flight, own, flight, PAIR, NB0)
    np.testing.assert_allclose(back[4:, 1], [partner[4, 1], partner[5, 1], 10.0, partner[7, 1]])


def test_the_baseline_records_the_partner_lacks_and_own_indicators_are_never_touched():
    own, partner = _pair([5.0, 5.0, 5.0], [9.0, 9.0, 9.0], own_other=[8.0, 0.0, 0.0])
    flight = np.array([0, 0, 1, 1, 2, 2, 3])
    partner_flight = np.array([0, 0, 1, 1, 2, 2, 4])
    # the partner's baseline deviates more too (its points 0-3 equal the unit's): untouched
    got = attribute(own, flight, partner, partner_flight, PAIR, NB0)
    np.testing.assert_allclose(got[:4], own[:4])
    # points 4, 5: the partner's records of flight 2 deviate more: given; point 6 (flight 3): no partner record
    np.testing.assert_allclose(got[4:, 1], [10.0, 10.0, own[6, 1]])
    np.testing.assert_array_equal(got[:, 0], own[:, 0])
    np.testing.assert_array_equal(attribute(own, flight, partner, partner_flight, np.array([False, False]), NB0), own)


def test_records_are_matched_by_flight_and_rank_not_by_position():
    own, partner = _pair([5.0, 5.0], [9.0, 1.0])
    flight = np.array([0, 0, 1, 1, 2, 2])
    # the partner's last two points are flight 2's first record and flight 3's: own point 4 meets
    # partner point 4 (flight 2, rank 0), own point 5 (flight 2, rank 1) meets nothing
    got = attribute(own, flight, partner, np.array([0, 0, 1, 1, 2, 3]), PAIR, NB0)
    np.testing.assert_allclose(got[4:, 1], [10.0, own[5, 1]])


def test_partners_pairs_the_two_actuators_of_one_aircraft_in_one_campaign():
    keys = [("healthy", 1, 1), ("healthy", 1, 2), ("crack", 1, 1), ("crack", 2, 2), ("crack", 1, 2)]
    assert partners(keys) == {0: 1, 1: 0, 2: 4, 4: 2}


def test_deviations_are_in_baseline_standard_deviations():
    x = np.concatenate([np.array([[1.0], [3.0], [1.0], [3.0]]), np.array([[2.0 + 4 * np.std([1, 3, 1, 3], ddof=1)]])])
    np.testing.assert_allclose(deviations(x, 4)[:, 0], [1 / 1.1547005383792515] * 4 + [4.0], rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# through the PHM system: a worn rod end seen by both actuators of its pair

NB = 20
NAMES = ("sine_gain_m_a", "yd_std_m")


def _series(rng, aircraft, actuator, campaign, n, *, mode=-1, onset=None, share=0.0, carrier_rate=1.0):
    """A pair indicator (the LVDT difference spread, 2 µm ± 0.05 µm) that a carrier's play raises by
    0.1 µm per % of critical and its partner's by ``share`` of that, and a gain that never moves."""
    size = np.zeros((n, 4))
    k = np.arange(n) - (onset if onset is not None else n)
    play = np.where(k >= 0, np.minimum(100.0, 5.0 + carrier_rate * k), 0.0)
    if mode >= 0:
        size[:, mode] = play
    yd = 2e-6 + 1e-7 * (play if mode >= 0 else share * play) + 5e-8 * rng.standard_normal(n)
    gain = 0.09 + 2e-5 * rng.standard_normal(n)
    flight = np.arange(n) // 2
    t_fh = 5.0 * flight
    t_amb = 288.0 + 15.0 * rng.standard_normal(n)
    eol = float(t_fh[-1] + 5.0) if mode >= 0 else float("nan")
    onset_fh = float(t_fh[onset]) if onset is not None else float("nan")
    truth = IND.Truth(size_pct=size, t_fluid_k=t_amb, rul_fh=np.full(n, 100.0), censored=np.zeros(n, bool), mode=mode,
                      t_onset_fh=onset_fh, t_eol_fh=eol)
    return IND.ActuatorSeries(unit=aircraft, actuator=actuator, campaign=campaign, t_fh=t_fh, air_h=np.full(n, 5.0),
                              flight=flight, x=np.stack([gain, yd], 1), cov=np.stack([t_amb, np.full(n, 30.0)], 1),
                              names=NAMES, truth=truth)


def _shared_play_study(share: float):
    """Six aircraft, each with a worn rod end on one actuator from point 40 and a healthy partner whose
    LVDT-difference spread rises by ``share`` of the carrier's rise."""
    rng = np.random.default_rng(3)
    units = [Unit(_series(rng, a, act, "healthy", 60), "healthy") for a in range(1, 7) for act in (1, 2)]
    for a in range(1, 7):
        worn, n = (1 if a % 2 else 2), 40 + 96
        units.append(Unit(_series(rng, a, worn, "backlash", n, mode=3, onset=40), "carrier"))
        sib = _series(rng, a, 3 - worn, "backlash", n, share=share, onset=40)
        units.append(Unit(dataclasses.replace(sib, truth=dataclasses.replace(sib.truth, t_onset_fh=100.0)), "sibling"))
    return units


def _system(isolate_pairs: bool):
    dcfg = DET.DetectionConfig(n_baseline=NB, window=6)
    return EV.PHMSystem(modes=("backlash",), n_baseline=NB,
                        selector=FixedSelector(features=(("backlash", "yd_std_m"),), fallback=P.FitnessSelector()),
                        detectors=(P.BandDetector(dcfg),), technique="band",
                        classifier=P.EvidenceMLP(modes=("backlash",), config=CL.TrainConfig(width=4, n_outer=3, n_inner=60)),
                        class_points=2, isolate_pairs=isolate_pairs)


@pytest.fixture(scope="module")
def shared_play():
    units = _shared_play_study(share=0.3)
    out = {}
    for iso in (False, True):
        st = EV.evaluate(_system(iso), units, jax.random.key(0))
        out[iso] = dict(P.pool({0: P.score(st)}), study=st)
    return out


def test_the_healthy_partners_alarms_are_cleared_and_the_carriers_detections_kept(shared_play):
    off, on = shared_play[False], shared_play[True]
    sib_off = off["false_alarms"]["groups"]["siblings"]["events"]["band"]
    sib_on = on["false_alarms"]["groups"]["siblings"]["events"]["band"]
    assert sib_off >= 6  # every partner alarms on the shared rise without isolation
    assert sib_on == 0
    assert on["false_alarms"]["groups"]["healthy_fleet"]["events"]["band"] == \
        off["false_alarms"]["groups"]["healthy_fleet"]["events"]["band"]
    first = {iso: {o.unit.key: o.first["band"] for o in shared_play[iso]["study"].units if o.unit.role == "carrier"}
             for iso in (False, True)}
    assert first[True] == first[False] and all(k >= 0 for k in first[True].values())
    assert on["detection"]["band"]["backlash"]["detected"] == 6
