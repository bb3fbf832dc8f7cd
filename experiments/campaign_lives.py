r"""The fault lives of a run-to-failure campaign from its usage phase alone (no record simulated).

    python experiments/campaign_lives.py --config configs/paper.toml --campaign spool_wear
        [--aircraft 3,8] [--chunk 200] [--out lives.json]

Draws the campaign's fault models as `ehsa_jax.fleet` does (its own key, each carrier's critical
size where the mode's is the unit's), takes the carriers (or those of ``--aircraft``, 1-based) with
their own per-aircraft flight keys, so that their flights are the campaign's, and flies the usage
and fault-growth phase (`ehsa_jax.fleet.chunk.usage_function`) ``--chunk`` flights at a time until
every carrier has failed or the campaign's ``max_flights`` is reached. Prints, per carrier and
actuator, the onset flight, the flight after which it failed, the life from onset in flights and
flight hours, and the size in % of critical at the end; ``--out`` writes the same as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

from ehsa_jax import fleet  # noqa: E402
from ehsa_jax.faults import usage_measures  # noqa: E402
from ehsa_jax.fleet.chunk import usage_function  # noqa: E402
from ehsa_jax.fleet.laws import fault_laws, fault_models, faulty_aircraft  # noqa: E402
from ehsa_jax.fleet.state import initial  # noqa: E402


def _take(tree, idx):
    return jax.tree.map(lambda a: a[idx], tree)


def lives(config: Path, campaign: str, aircraft=None, chunk: int = 200, progress=print) -> dict:
    """The lives of ``campaign``'s carriers (module doc). **Returns:** a dict with ``per_actuator``
    rows (aircraft 1-based, actuator 1-based, mode, onset flight, failure flight or None, life in
    flights and FH, final size %) and the settings."""
    cfg, nominal = fleet.load_campaign(config)
    camp = next((c for c in cfg.faults if c.name == campaign), None)
    if camp is None:
        raise SystemExit(f"error: no campaign {campaign!r} in {config}; campaigns: {', '.join(c.name for c in cfg.faults)}")
    laws = fault_laws()
    models = fault_models(cfg, camp, laws, nominal)
    idx = np.flatnonzero(faulty_aircraft(models, cfg.aircraft))
    if aircraft:
        idx = np.asarray([a - 1 for a in aircraft if a - 1 in set(idx.tolist())], int)
    if idx.size == 0:
        raise SystemExit("error: none of the aircraft asked for carries a fault in this campaign")
    _, state = initial(cfg, nominal)
    models = _take(models, idx)
    state = eqx.tree_at(lambda s: (s.key, s.faults, s.usage, s.active), state,
                        (state.key[idx], _take(state.faults, idx), _take(state.usage, idx), state.active[idx]))
    fn = usage_function(cfg, laws, n_flights=chunk, measures=usage_measures(camp.modes))
    present = np.asarray(models.present)  # (n, 2, n_modes)
    names = [m for m in models.names]
    fail_at = np.full(present.shape, -1)
    size_end = np.zeros(present.shape)
    hours = np.zeros(idx.size)
    hours_at_fail = np.full(present.shape, np.nan)
    t0 = time.perf_counter()
    done = 0
    while done < camp.max_flights:
        state, out = fn(models, state)
        fails = np.asarray(out["fails"])  # (n, C, 2): failed at the end of the flight (any mode)
        size = np.asarray(out["size_pct"])  # (n, C, 2, n_modes), during each flight
        h0 = np.asarray(out["hours0"])  # (n, C)
        air = np.asarray(out["summary"]["air_time_h"])
        flight = np.asarray(out["flight"])
        for c in range(fails.shape[1]):
            newly = fails[:, c, :, None] & (fail_at < 0) & present  # the modes the actuator carries
            fail_at = np.where(newly, flight[c], fail_at)
            hours_at_fail = np.where(newly, (h0[:, c] + air[:, c])[:, None, None], hours_at_fail)
        size_end = size[:, -1]
        hours = h0[:, -1] + air[:, -1]
        done = int(flight[-1]) + 1
        progress(f"flights {done}: failed {int(np.sum(fail_at >= 0))} of {int(present.sum())} "
                 f"({time.perf_counter() - t0:.0f} s)")
        if np.all(fail_at[present] >= 0) or not np.any(np.asarray(state.active)):
            break
    rows = []
    for a, j, m in zip(*np.nonzero(present)):
        model = models.all()[m]
        onset = int(np.asarray(model.onset_flight)[a, j])
        ff = int(fail_at[a, j, m]) if fail_at[a, j, m] >= 0 else None
        rows.append(dict(aircraft=int(idx[a]) + 1, actuator=int(j) + 1, mode=names[m], onset_flight=onset,
                         failure_flight=ff, life_flights=None if ff is None else ff - onset,
                         failure_fh=None if ff is None else float(hours_at_fail[a, j, m]),
                         critical=float(np.asarray(model.critical)[a, j]), final_size_pct=float(size_end[a, j, m])))
    return dict(config=str(config), campaign=campaign, max_flights=camp.max_flights, flights_flown=done,
                wall_s=time.perf_counter() - t0, hours_flown=hours.tolist(), per_actuator=rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.toml")
    ap.add_argument("--campaign", required=True)
    ap.add_argument("--aircraft", default="", help="comma-separated 1-based aircraft (default: the carriers)")
    ap.add_argument("--chunk", type=int, default=200, help="flights per usage call")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    aircraft = [int(a) for a in args.aircraft.split(",") if a]
    res = lives(args.config, args.campaign, aircraft, args.chunk)
    for r in res["per_actuator"]:
        print(json.dumps(r))
    if args.out:
        args.out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
