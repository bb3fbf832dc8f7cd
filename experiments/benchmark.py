"""ehsa_jax benchmarks: simulator, campaign, particle filter, calibration.

    python experiments/benchmark.py [--only simulator,campaign,particle_filter,calibration] [--quick]

Each section runs in its own Python process (its own JAX configuration: two host devices so
that a sharded batch can use both cores; float64 where the section needs it) and returns
records; this driver prints one JSON object per line, then a table. Every record has
``section``, ``metric``, ``value``, ``unit`` and, where a baseline was measured in the same run,
``baseline``, ``baseline_value`` and ``ratio`` (ours over the baseline for rates, the baseline's
time over ours for times: > 1 is better). Compile time is its own metric (``compile_s``).
These are figures, not timed tests: each is a median of repeats and ratios are taken within one
run. Before each section the driver waits until the 1-minute load average is below
``--max-load`` (default 0.5; up to ``--wait`` seconds) so that the figures are taken on an idle
machine, and every record carries the load before and after its section (``load_before``,
``load_after``) and the section's configuration (``config``: quick, XLA flags, Python and JAX
versions).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SECTIONS = {
    "simulator": "bench_simulator",
    "campaign": "bench_campaign",
    "particle_filter": "bench_particle_filter",
    "calibration": "bench_calibration",
}


def wait_for_idle(max_load: float, wait_s: float) -> float:
    """Wait until the 1-minute load average is below ``max_load`` (at most ``wait_s``); return it."""
    t0 = time.time()
    load = os.getloadavg()[0]
    while load >= max_load and time.time() - t0 < wait_s:
        time.sleep(5.0)
        load = os.getloadavg()[0]
    return load


def _config(quick: bool, env: dict) -> dict:
    try:
        import jax

        jax_version = jax.__version__
    except ImportError:  # pragma: no cover
        jax_version = "?"
    return dict(quick=quick, xla_flags=env.get("XLA_FLAGS", ""), python=platform.python_version(), jax=jax_version,
                cpus=os.cpu_count())


def run_section(name: str, quick: bool, max_load: float = 0.5, wait_s: float = 600.0) -> list[dict]:
    module = SECTIONS[name]
    if not (HERE / f"{module}.py").exists():
        return [{"section": name, "metric": "missing", "value": float("nan"), "unit": "-", "note": f"{module}.py not found"}]
    code = (
        "import json, sys; sys.path.insert(0, %r); import %s as m\n"
        "for r in m.run(quick=%r): print('@@' + json.dumps(r, default=float), flush=True)\n" % (str(HERE), module, quick)
    )
    from ehsa_jax import xla_flags

    env = dict(os.environ)
    env["XLA_FLAGS"] = xla_flags.with_device_count(env.get("XLA_FLAGS", ""), 2)
    xla_flags.configure(env)  # what the section's process gets when it imports the package
    load_before = wait_for_idle(max_load, wait_s)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    load_after = os.getloadavg()[0]
    records = [json.loads(line[2:]) for line in proc.stdout.splitlines() if line.startswith("@@")]
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-5:]
        records.append({"section": name, "metric": "error", "value": float("nan"), "unit": "-", "note": " | ".join(tail)})
    config = _config(quick, env)
    for r in records:
        r.setdefault("load_before", round(load_before, 2))
        r.setdefault("load_after", round(load_after, 2))
        r.setdefault("config", config)
    return records


def table(records: list[dict]) -> str:
    lines = [f"{'section':<16}{'metric':<40}{'value':>14}  {'unit':<14}{'baseline':<22}{'baseline value':>15}{'ratio':>9}"
             f"{'load':>6}"]
    for r in records:
        base = r.get("baseline", "")
        bval = r.get("baseline_value")
        ratio = r.get("ratio")
        lines.append(
            f"{r['section']:<16}{r['metric']:<40}{r['value']:>14.4g}  {r.get('unit', ''):<14}{base:<22}"
            f"{'' if bval is None else format(bval, '.4g'):>15}{'' if ratio is None else format(ratio, '.3g'):>9}"
            f"{r.get('load_before', float('nan')):>6.2f}"
        )
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections")
    ap.add_argument("--quick", action="store_true", help="shorter runs (CI-sized)")
    ap.add_argument("--max-load", type=float, default=0.5, help="wait before each section until the load is below this")
    ap.add_argument("--wait", type=float, default=600.0, help="longest wait for an idle machine per section [s]")
    args = ap.parse_args(argv)
    names = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = sorted(set(names) - set(SECTIONS))
    if unknown:
        ap.error(f"unknown section(s) {unknown}; allowed: {sorted(SECTIONS)}")
    records = []
    for name in names:
        recs = run_section(name, args.quick, args.max_load, args.wait)
        for r in recs:
            print(json.dumps(r, default=float), flush=True)
        records.extend(recs)
    print()
    print(table(records))


if __name__ == "__main__":
    main()
