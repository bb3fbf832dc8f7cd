"""ehsa_jax benchmarks: simulator, campaign, particle filter, calibration.

    python experiments/benchmark.py [--only simulator,campaign,particle_filter,calibration] [--quick]

Each section runs in its own Python process (its own JAX configuration: two host devices so
that a sharded batch can use both cores; float64 where the section needs it) and returns
records; this driver prints one JSON object per line, then a table. Every record has
``section``, ``metric``, ``value``, ``unit`` and, where a baseline was measured in the same run,
``baseline``, ``baseline_value`` and ``ratio`` (ours over the baseline for rates, the baseline's
time over ours for times: > 1 is better). Compile time is its own metric (``compile_s``).
These are figures, not timed tests: the machine is shared and noisy, so each is a median of
repeats and ratios are taken within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SECTIONS = {
    "simulator": "bench_simulator",
    "campaign": "bench_campaign",
    "particle_filter": "bench_particle_filter",
    "calibration": "bench_calibration",
}


def run_section(name: str, quick: bool) -> list[dict]:
    module = SECTIONS[name]
    if not (HERE / f"{module}.py").exists():
        return [{"section": name, "metric": "missing", "value": float("nan"), "unit": "-", "note": f"{module}.py not found"}]
    code = (
        "import json, sys; sys.path.insert(0, %r); import %s as m\n"
        "for r in m.run(quick=%r): print('@@' + json.dumps(r, default=float), flush=True)\n" % (str(HERE), module, quick)
    )
    env = dict(os.environ)
    env.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    records = [json.loads(line[2:]) for line in proc.stdout.splitlines() if line.startswith("@@")]
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-5:]
        records.append({"section": name, "metric": "error", "value": float("nan"), "unit": "-", "note": " | ".join(tail)})
    return records


def table(records: list[dict]) -> str:
    lines = [f"{'section':<16}{'metric':<40}{'value':>14}  {'unit':<14}{'baseline':<22}{'baseline value':>15}{'ratio':>9}"]
    for r in records:
        base = r.get("baseline", "")
        bval = r.get("baseline_value")
        ratio = r.get("ratio")
        lines.append(
            f"{r['section']:<16}{r['metric']:<40}{r['value']:>14.4g}  {r.get('unit', ''):<14}{base:<22}"
            f"{'' if bval is None else format(bval, '.4g'):>15}{'' if ratio is None else format(ratio, '.3g'):>9}"
        )
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections")
    ap.add_argument("--quick", action="store_true", help="shorter runs (CI-sized)")
    args = ap.parse_args(argv)
    names = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = sorted(set(names) - set(SECTIONS))
    if unknown:
        ap.error(f"unknown section(s) {unknown}; allowed: {sorted(SECTIONS)}")
    records = []
    for name in names:
        recs = run_section(name, args.quick)
        for r in recs:
            print(json.dumps(r, default=float), flush=True)
        records.extend(recs)
    print()
    print(table(records))


if __name__ == "__main__":
    main()
