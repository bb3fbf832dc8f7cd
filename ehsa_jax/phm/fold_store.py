r"""Finished folds of an evaluation kept on disk, so that a run killed in its report resumes at the next fold.

`ehsa_jax.phm.evaluate` runs the study fold by fold; a fold's outcome (its `FoldRecord` and its
units' `UnitOutcome`\ s) is a deterministic function of the system, the units, the fold and the
evaluation key. `FoldStore` writes each finished fold to ``folder/fold_<i>.pkl`` (atomically,
`ehsa_jax.io.atomic_write_bytes`) under an identity made of the caller's ``identity`` (the
configuration, seed and code of the report: `ehsa_jax.report.report_identity`), a digest of the
units' data and the fold's name and aircraft; `FoldStore.load` gives a fold back only when all of
them match, so a stale file (other data, code or settings) is computed again, never reused.

A fold read back equals the fold computed: the outcomes are pickled whole (NumPy arrays bit for
bit), each `UnitOutcome`'s unit stored by its key and re-attached from the study's units. The
prognosers' fits that a loaded fold made are not stored: a later fold that needs one fits it again
from the same key and lives, which gives the same fit.

The files are Python pickles of the package's own classes: they are read only from the run's own
output folder, and only by the code whose source the identity hashes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import pickle
from pathlib import Path
from typing import Optional, Sequence

from .. import io

__all__ = ["FoldStore", "units_digest"]

_FORMAT = 1


def units_digest(units: Sequence) -> str:
    """A digest of the study's units (their series, truth, role and flight log) ``str`` (16 hex)."""
    return hashlib.sha256(pickle.dumps(list(units), protocol=5)).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class FoldStore:
    """Finished folds of one evaluation in ``folder`` (module doc), valid for ``identity``."""

    folder: Path
    identity: str

    def _path(self, index: int) -> Path:
        return Path(self.folder) / f"fold_{int(index)}.pkl"

    def _key(self, digest: str, name: str, evaluated: tuple, training: tuple) -> str:
        text = repr((_FORMAT, self.identity, digest, name, tuple(evaluated), tuple(training)))
        return hashlib.sha256(text.encode()).hexdigest()

    def save(self, index: int, digest: str, record, outcomes: Sequence) -> Path:
        """Write fold ``index`` (its `FoldRecord` and `UnitOutcome` list) for the units of ``digest``."""
        Path(self.folder).mkdir(parents=True, exist_ok=True)
        key = self._key(digest, record.name, record.evaluated, record.training)
        stripped = [dataclasses.replace(o, unit=o.unit.key) for o in outcomes]
        data = pickle.dumps(dict(key=key, record=record, outcomes=stripped), protocol=5)
        return io.atomic_write_bytes(self._path(index), data)

    def load(self, index: int, digest: str, name: str, evaluated: tuple, training: tuple,
             units: Sequence) -> Optional[tuple]:
        """Fold ``index`` as ``(record, outcomes)`` when its file holds this fold of these units
        under this identity, else None (no file, another identity, or a file this code cannot read)."""
        path = self._path(index)
        if not path.is_file():
            return None
        try:
            data = pickle.loads(path.read_bytes())
        except Exception:  # a foreign or older file: computed again, then overwritten
            return None
        if not isinstance(data, dict) or data.get("key") != self._key(digest, name, evaluated, training):
            return None
        by_key = {u.key: u for u in units}
        try:
            outcomes = [dataclasses.replace(o, unit=by_key[o.unit]) for o in data["outcomes"]]
        except KeyError:
            return None
        return data["record"], outcomes
