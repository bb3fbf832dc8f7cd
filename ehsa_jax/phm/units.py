r"""The units of a study: every actuator's series from the campaigns' datasets, with its role and flight log.

A study is the healthy campaign and its run-to-failure campaigns (`ehsa_jax.fleet.run_campaign`).
`study_units` turns their datasets into `Unit`\ s:

- ``"healthy"``: each actuator of the healthy campaign (a baseline, then healthy points);
- ``"carrier"``: each actuator of a fault campaign that carries a fault mode;
- ``"sibling"``: the other actuator of a faulty aircraft: healthy, but it shares the surface, the
  fluid and, for the LVDT difference, the faulty partner's rod.

A fault campaign may skip the records of flights before any fault has appeared (its reduced
schedule); those flights are the healthy campaign's flights of the same aircraft, so the fault
campaign's series are completed with the healthy campaign's points
(`ehsa_jax.diagnostics.indicators.fill_from_healthy`): this is the assembly of what the aircraft
recorded, a step of the simulation, not of the PHM system.

Each unit's `ehsa_jax.diagnostics.indicators.Truth` holds the true onset (the flight hours before
the first flight during which the aircraft carried a fault, from the flight table, not the first
*recorded* point) and the end of life; it scores the unit and trains the stages of the other
aircraft's folds. `blind` gives the view of a unit its own diagnosis may read: the truth removed.
The flight log (`ehsa_jax.phm.lives.FlightLog`) of a fault campaign's unit holds every flight of its
aircraft with the on-board usage estimates of the actuator (`ehsa_jax.faults.onboard`).
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import numpy as np

from .. import io
from ..diagnostics import indicators as IND
from ..faults import onboard as OB
from .lives import FlightLog

__all__ = ["Unit", "ROLES", "study_units", "blind", "true_onsets", "sibling_mode"]

ROLES = ("healthy", "carrier", "sibling")


@dataclasses.dataclass(frozen=True)
class Unit:
    """One actuator of a study (module doc): ``series`` its points (and truth), ``role`` one of
    `ROLES`, ``log`` its aircraft's `FlightLog` (None for the healthy campaign's units)."""

    series: IND.ActuatorSeries
    role: str
    log: Optional[FlightLog] = None

    @property
    def aircraft(self) -> int:
        return self.series.unit

    @property
    def actuator(self) -> int:
        return self.series.actuator

    @property
    def campaign(self) -> str:
        return self.series.campaign

    @property
    def key(self) -> tuple[str, int, int]:
        """``(campaign, aircraft, actuator)``: the unit's identity in the study."""
        return (self.campaign, self.aircraft, self.actuator)

    @property
    def mode(self) -> int:
        """The mode index it carries (a carrier); −1 for a healthy unit and a sibling (`sibling_mode`)."""
        return self.series.truth.mode


def blind(u: Unit) -> Unit:
    """The unit without its truth: what its own diagnosis and prognosis may read."""
    return dataclasses.replace(u, series=dataclasses.replace(u.series, truth=None))


def true_onsets(ds: io.Dataset) -> dict[int, float]:
    """Per aircraft of a campaign, the flight hours before the first flight during which one of its
    actuators carried a fault (flight table; aircraft without a fault are absent) [FH]."""
    f = ds.flights
    size = np.stack([np.asarray(f[f"{n}_{a}"]) for n in io.T_VARS for a in (1, 2)], axis=-1)
    faulty = np.any(size != 0, axis=-1)
    before = np.asarray(f["acc_flight_hours"], float) - np.asarray(f["air_time_h"], float)
    unit, flight = np.asarray(f["unit"]).astype(int), np.asarray(f["flight"]).astype(int)
    out: dict[int, float] = {}
    for u in np.unique(unit[faulty]):
        m = (unit == u) & faulty
        out[int(u)] = float(before[m][np.argmin(flight[m])])
    return out


def _log(ds: io.Dataset, aircraft: int, actuator: int) -> FlightLog:
    """The flight log of one actuator of a fault campaign (module doc)."""
    f = ds.flights
    m = np.asarray(f["unit"]).astype(int) == aircraft
    order = np.argsort(np.asarray(f["flight"])[m], kind="stable")
    idx = np.flatnonzero(m)[order]
    usage = {}
    for name in OB.UNITS:
        col = name if name in OB.PER_AIRCRAFT else f"{name}_{actuator}"
        if col in f:
            usage[name] = np.asarray(f[col])[idx]
    after = np.asarray(f["acc_flight_hours"], float)[idx]
    air = np.asarray(f["air_time_h"], float)[idx]
    return FlightLog(flight=np.asarray(f["flight"]).astype(int)[idx], t_fh=after - air, air_h=air, usage=usage)


def study_units(healthy: io.Dataset, faults: dict[str, io.Dataset], *, n_min: int = 0) -> list[Unit]:
    """The units of a study (module doc), from the healthy campaign's dataset and the fault
    campaigns' (``{name: dataset}``); units with fewer than ``n_min`` points are left out."""
    out = [Unit(s, "healthy") for s in IND.actuator_series(healthy)]
    by_key = {(u.aircraft, u.actuator): u.series for u in out}
    for ds in faults.values():
        free = IND.fault_free_flights(ds)
        onset = true_onsets(ds)
        for s in IND.actuator_series(ds):
            if (s.unit, s.actuator) in by_key:
                s = IND.fill_from_healthy(s, by_key[(s.unit, s.actuator)], free.get(s.unit, set()))
            if s.unit not in onset:  # a healthy control flown with the faulty aircraft: the healthy campaign's
                continue
            s = dataclasses.replace(s, truth=dataclasses.replace(s.truth, t_onset_fh=onset[s.unit]))
            out.append(Unit(s, "carrier" if s.truth.mode >= 0 else "sibling", _log(ds, s.unit, s.actuator)))
    return [u for u in out if u.series.n >= n_min]


def sibling_mode(units: Sequence[Unit], u: Unit) -> int:
    """The mode a sibling's partner carries (−1 for any other unit)."""
    if u.role != "sibling":
        return -1
    return next((v.mode for v in units if v.role == "carrier" and v.campaign == u.campaign and v.aircraft == u.aircraft), -1)
