"""Symbolic regression of degradation trends: ehsa_jax against gplearn on the same data.

Three C-MAPSS-style trends (exponential, power law, exponential approach to a floor) sampled at
101 points with Gaussian noise (sd 0.02), three seeds each. For each method: the selected
expression, its size, the error against the noisy data and against the noiseless truth, wall
time. gplearn (genetic programming) is not a dependency of ehsa_jax: install it beside the
project to include it (``pip install gplearn``), otherwise only ehsa_jax is run.
Measured on 2026-12-14 (2-core CPU, loaded): ehsa_jax recovered the exponential and power-law
structure on every seed with truth errors 4e-6..2e-4 in 3-10 s; gplearn (population 2000,
30 generations) reached 2e-4..4e-3 in 20-76 s with larger expressions.

    python experiments/compare_symbolic_regression.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from ehsa_jax.phm import degradation as D  # noqa: E402

CASES = {
    "exp: 0.2 exp(0.025 t) + 0.5": lambda t: 0.2 * np.exp(0.025 * t) + 0.5,
    "power: 0.05 + 0.003 t^1.5": lambda t: 0.05 + 0.003 * t**1.5,
    "cmapss-like: 1 - 0.02 exp(0.04 t)": lambda t: 1 - 0.02 * np.exp(0.04 * t),
}


def run_gplearn(seed, t, y, tt):
    from gplearn.functions import make_function
    from gplearn.genetic import SymbolicRegressor

    def _pexp(x):
        with np.errstate(over="ignore"):
            return np.exp(np.minimum(x, 50.0))

    pexp = make_function(function=_pexp, name="exp", arity=1)
    s = (t / 100.0)[:, None]
    g = SymbolicRegressor(population_size=2000, generations=30,
                          function_set=("add", "sub", "mul", "div", "log", "sqrt", pexp),
                          parsimony_coefficient=0.0005, random_state=seed, n_jobs=1, const_range=(-5.0, 5.0),
                          init_depth=(2, 5), p_crossover=0.7, p_subtree_mutation=0.1, p_hoist_mutation=0.05,
                          p_point_mutation=0.1, max_samples=1.0)
    t0 = time.perf_counter()
    g.fit(s, y)
    return g, time.perf_counter() - t0, g.predict((tt / 100.0)[:, None]), g.predict(s)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args(argv)
    try:
        import gplearn  # noqa: F401

        have_gp = True
    except ImportError:
        have_gp = False
    t = np.linspace(0, 100, 101)
    tt = np.linspace(0, 100, 1001)
    rows = []
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)
        for name, f in CASES.items():
            y = f(t) + 0.02 * rng.standard_normal(t.size)
            t0 = time.perf_counter()
            r = D.symbolic_regression(jax.random.key(seed), t, y)
            el = time.perf_counter() - t0
            m = r.model
            rows.append(dict(method="ehsa_jax", case=name, seed=seed, time_s=el, size=int(m.size), train_mse=float(m.mse),
                             truth_mse=float(np.mean((np.asarray(m(tt)) - f(tt)) ** 2)), expr=str(m)))
            print(json.dumps(rows[-1]), flush=True)
            if have_gp:
                g, el, pred, fit = run_gplearn(seed, t, y, tt)
                rows.append(dict(method="gplearn", case=name, seed=seed, time_s=el, size=int(g._program.length_),
                                 train_mse=float(np.mean((fit - y) ** 2)), truth_mse=float(np.mean((pred - f(tt)) ** 2)),
                                 expr=str(g._program)))
                print(json.dumps(rows[-1]), flush=True)
    print(f"\n{'method':<10}{'case':<36}{'seed':>5}{'size':>6}{'truth mse':>12}{'time [s]':>10}")
    for r in rows:
        print(f"{r['method']:<10}{r['case']:<36}{r['seed']:>5}{r['size']:>6}{r['truth_mse']:>12.2e}{r['time_s']:>10.1f}")
    if not have_gp:
        print("\n(gplearn not installed: only ehsa_jax was run)")


if __name__ == "__main__":
    main()
