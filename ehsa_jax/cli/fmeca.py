"""``ehsa-jax fmeca``: the failure modes of the actuator pair scored and ranked (the paper §8, Table 1).

Reads the scoring rules and the scored modes (``configs/fmeca.toml`` or ``--file``), scores each
mode for defect rate, severity, testability and replaceability, and prints them ranked by
criticality (`ehsa_jax.faults.fmeca`); ``--json`` writes the rows as JSON instead.
"""

from __future__ import annotations

import json
from pathlib import Path

HELP = "score and rank the failure modes (FMECA, the paper's Table 1)"


def add_arguments(p) -> None:
    p.add_argument("--file", type=Path, default=None,
                   help="FMECA rules and modes (TOML) (default: the shipped configs/fmeca.toml)")
    p.add_argument("--json", action="store_true", help="print the ranked rows as JSON")


def run(args) -> int:
    from ..config import ConfigError, load_toml
    from ..faults.fmeca import fmeca_table, format_table

    if args.file is not None:
        if not Path(args.file).exists():
            raise ConfigError(f"--file {args.file}: no such file (an FMECA TOML such as configs/fmeca.toml)")
        load_toml(args.file)  # a directory, binary, empty or malformed file: ConfigError naming it
    rows = fmeca_table(args.file)
    print(json.dumps(rows, indent=2) if args.json else format_table(rows))
    return 0
