"""Which flights of a chunk fly their records, when a campaign ends, and which chunk sizes may resume it.

**Reduced schedule** (per fault campaign, ``window_every`` N, ``check_every`` M,
``dense_above_pct`` p, ``usage_every`` U, ``dense_from_onset``). A rod-end life is 1,600–4,000
flights of 5 h, and the paper observes the backlash only in the on-ground checks, so the long
healthy part of a life need not be flown at full record density. While no faulty active aircraft
has a fault above p % of its critical size (status at the start of the chunk), a chunk is
*sparse*: in-flight windows only on flights with ``flight mod N = 0`` and checks only on
``flight mod M = 0`` (N and M divide the chunk, so every sparse chunk has the same slots:
`Schedule.window_slots`, `Schedule.check_slots`); once one fault passes p %, every chunk is
*dense* (windows and checks on every flight). The whole fleet flies the same schedule (the
aircraft fly in step). Records not flown are flagged (``has_w`` / ``has_c``) and absent from the
dataset; its flight table marks which flights have windows and checks. A p just above 0 (0.01 %)
makes the flights before the onset sparse and every flight after it dense; the chunk that holds
the onset stays sparse (the decision is taken at its start), unless ``dense_from_onset``: then the
chunk that holds the earliest drawn onset flight of an active faulty aircraft, and every chunk
after it, is dense (the fault models are drawn before the campaign, `ehsa_jax.fleet.laws`, so the
onsets are known), and the records around the onset are those of an every-flight schedule. p = 100
keeps a whole life sparse. A sparse flight still pays the usage/fault phase in full, so the
schedule bounds a campaign's cost at that phase, not at zero. What it costs: in the sparse part,
1/N of the in-flight feature points and 1/M of the check points before p % (a detector sees the
fault later, by up to N or M flights per point it needs); nothing after p %.

**Usage tracks** (U, 1 or even, dividing N and the chunk). With U > 1 a sparse chunk draws the
usage track of the first two flights of every U only (one per active actuator: the two alternate
flight by flight, and the active one carries the load); flight f takes the usage increments and
the summary of flight U⌊f/U⌋ + f mod 2 (the flight table's ``usage_flight``,
`ehsa_jax.fleet.config.FaultCampaign.usage_slots`), while its checks and windows stay its own
(drawn from its own key; a window flight, a multiple of N, has its own track). The faults then grow
by the same per-flight usage repeated U/2 times, so a life's accumulated usage keeps its mean and
the flight-to-flight scatter of its sum grows by √(U/2). That suits a wear law, linear in a usage
that every flight contributes (the rod-end bearing work); not a law driven by rare events (the jet
pipe's gust excess), whose jumps it would repeat.

The measured costs and savings of N, M and U are in docs/design.md ("The campaign in chunks").

**The end of a fault campaign.** Chunks run until every faulty aircraft has failed or
``max_flights`` is reached (`finished`, at each chunk boundary), so the campaign holds the flights
up to the first chunk boundary after its last failure.

**The chunk on resume.** The decisions above depend only on the checkpointed state, so a resumed
run takes the same schedule; the chunk itself is an execution setting, not part of the campaign's
identity (`ehsa_jax.fleet.identity`), and a run may go on in chunks of another size where
`check_resume_chunk` allows it: a run in chunks of c' restarts at a checkpointed flight that is a
multiple of c', and a campaign with a reduced schedule keeps the chunk it was started with (its
dense/sparse decisions fall on the chunk boundaries). A checkpoint of a campaign that is complete
(nothing left to fly) is read back with any chunk.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import numpy as np

from .. import distributed as DIST
from ..errors import ConfigError
from .config import FaultCampaign
from .laws import FaultLaws, onset_flights


@dataclasses.dataclass(frozen=True)
class Schedule:
    """The record schedule of one campaign flown in chunks of ``chunk`` flights (module doc).

    ``window_slots`` / ``check_slots``: the flights (0..chunk−1) of a sparse chunk whose windows /
    checks are flown, ``usage_slots`` the flights with a usage track of their own and each flight's
    source (`FaultCampaign.usage_slots`; None: every flight its own); all three None where the
    campaign has no reduced schedule (every chunk dense).
    """

    chunk: int
    window_slots: tuple[int, ...] | None = None
    check_slots: tuple[int, ...] | None = None
    usage_slots: tuple[tuple[int, ...], tuple[int, ...]] | None = None
    dense_above_pct: float = 0.0  # [% of critical]
    dense_from_onset: bool = False

    @property
    def reduced(self) -> bool:
        """Whether sparse chunks exist (a reduced schedule)."""
        return self.window_slots is not None


def campaign_schedule(fc: FaultCampaign | None, chunk: int) -> Schedule:
    """The schedule of fault campaign ``fc`` in chunks of ``chunk`` (the healthy campaign for None:
    every chunk dense)."""
    if fc is None or (fc.window_every == 1 and fc.check_every == 1 and fc.usage_every == 1):
        return Schedule(chunk)
    return Schedule(chunk, window_slots=tuple(range(0, chunk, fc.window_every)),
                    check_slots=tuple(range(0, chunk, fc.check_every)), usage_slots=fc.usage_slots(chunk),
                    dense_above_pct=fc.dense_above_pct, dense_from_onset=fc.dense_from_onset)


def finished(state, faulty: np.ndarray | None) -> bool:
    """Whether every faulty aircraft (``faulty`` ``(A,)``) has failed: the end of a fault campaign
    (never for the healthy campaign, ``faulty`` None)."""
    if faulty is None:
        return False
    return not bool(np.any(DIST.host(state.active) & faulty))


def dense_decision(schedule: Schedule, models, faulty: np.ndarray, laws: FaultLaws) -> Callable[..., bool]:
    """``dense(state) -> bool``: whether the chunk that starts at ``state`` is dense (module doc).

    ``models``: the fault models of the aircraft flown, ``faulty`` which of them carry a fault,
    ``laws`` the `FaultLaws` whose status gives the sizes in % of critical. Under several processes
    every process must call it with the same state (it gathers the state's fault sizes).
    """
    if not schedule.reduced:
        return lambda state: True
    onset = onset_flights(models) if schedule.dense_from_onset else None
    status = jax.jit(jax.vmap(laws.status))

    def dense(state) -> bool:
        active = DIST.host(state.active) & faulty
        if onset is not None and np.any(active & (onset < int(DIST.host(state.flight)) + schedule.chunk)):
            return True
        pct = DIST.host(status(models, state.faults)["size_pct"])  # (A, 2, n_T)
        hot = (np.max(pct, axis=(1, 2)) >= schedule.dense_above_pct) & active
        return bool(np.any(hot))

    return dense


def check_resume_chunk(where: str, schedule: Schedule, step: int, chunk_then: int | None) -> None:
    """Refuse to go on in chunks of ``schedule.chunk`` (the value of the key ``where``) from a
    checkpoint at flight ``step`` flown in chunks of ``chunk_then`` (None: not recorded), where the
    dataset would be neither run's (module doc, "The chunk on resume"). Call it only when flights
    are left to fly.

    **Raises:** `ConfigError` naming both chunk sizes.
    """
    chunk = schedule.chunk
    then = "an unrecorded size" if chunk_then is None else str(chunk_then)
    if step % chunk:
        raise ConfigError(
            f"{where} = {chunk}: the checkpoint to resume from holds {step} flights flown in chunks of {then}, and a "
            f"run in chunks of {chunk} restarts only at a multiple of {chunk} flights; resume in chunks of {then} "
            f"(or of a size that divides {step})")
    if schedule.reduced and chunk_then is not None and chunk_then != chunk:
        raise ConfigError(
            f"{where} = {chunk}: this campaign was flown in chunks of {chunk_then} under a reduced schedule, which "
            f"decides dense or sparse at every chunk boundary; it goes on only in chunks of {chunk_then}")
