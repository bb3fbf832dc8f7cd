"""What the on-board usage estimates cost against the fault laws' truth-based measures (docs/model.md §3.5).

Draws ``--flights`` flights of a campaign's scenario (configs/paper.toml by default), computes each
flight's usage measures twice, from the simulator's truth (`ehsa_jax.faults.usage.flight_measures`)
and from what the aircraft measures (`ehsa_jax.faults.onboard.onboard_measures`), and prints one
JSON line per measure: the mean and spread of the per-flight relative difference, the correlation,
and the relative difference of their sums over all flights (what a life accumulates).

    python experiments/onboard_usage.py --flights 40
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--flights", type=int, default=40)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from ehsa_jax import scenario as S
    from ehsa_jax.faults import onboard as OB
    from ehsa_jax.faults import usage as U
    from ehsa_jax.fleet.config import load_campaign

    cfg, _ = load_campaign(args.config)
    s = cfg.scenario

    def one(key, active):
        fl = S.sample_flight(key, s, jnp.float32)
        return U.flight_measures(fl, s, active), OB.onboard_measures(jax.random.fold_in(key, 1000), fl, s, active, U.MEASURES)

    n = args.flights
    act = jnp.arange(n) % 2
    tru, ob = jax.tree.map(np.asarray, jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(args.seed), n), act))
    a, act = np.arange(n), np.asarray(act)

    def dmg(c, sm):
        m = np.where(c > 0, sm / np.where(c > 0, c, 1.0), 0.0)
        return np.sum(c * m**3, axis=-1)

    g_t = np.asarray(U.MAGNET_T0_GRID_K)
    j = int(np.argmin(np.abs(g_t - 300.0)))
    lg = np.log(np.asarray(U.GUST_THRESHOLD_GRID_N))
    rows = {
        "crack: sum n dM^3 of the active valve": (dmg(tru["spring_cycles"][a, act], tru["spring_range_sum_a"][a, act]),
                                                  dmg(ob["ob_spring_cycles"][a, act], ob["ob_spring_range_sum_a"][a, act])),
        "demagnetization: excess above 300 K [K s]": (tru["magnet_excess_ks"][a, act, j], ob["ob_magnet_excess_ks"][a, act, j]),
        "jet pipe: gust excess above 1.5 kN [N]": (np.array([np.interp(math.log(1.5e3), lg, r) for r in tru["gust_excess_n"]]),
                                                   np.array([np.interp(math.log(1.5e3), lg, r) for r in ob["ob_gust_excess_n"]])),
        "rod end: bearing work of the active actuator [N m]": (tru["bearing_work_nm"][a, act], ob["ob_bearing_work_nm"][a, act]),
    }
    for name, (t, o) in rows.items():
        ok = t > 0
        rel = o[ok] / t[ok] - 1.0
        print(json.dumps(dict(measure=name, flights=int(ok.sum()), mean_rel_diff=float(np.mean(rel)),
                              std_rel_diff=float(np.std(rel)), corr=float(np.corrcoef(t, o)[0, 1]),
                              sum_rel_diff=float(o.sum() / t.sum() - 1.0))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
