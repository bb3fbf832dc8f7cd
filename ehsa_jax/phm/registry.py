"""The PHM system's stages by name: what ``[phm] detectors`` and ``[phm] prognosers`` may list.

A new detector or prognoser is a final subclass of `ehsa_jax.phm.stages.AbstractDetector` or
`AbstractPrognoser` with a ``name`` class attribute, and one line here (or, from outside the
package, one call of `register_detector` / `register_prognoser`). A detector is built from the
`ehsa_jax.diagnostics.detection.DetectionConfig` of the ``[phm]`` table (``cls(config)``); a
prognoser from its per-mode settings and the campaign's law constants of the mode
(``cls.from_settings(mode, settings, constants)`` where it defines it, else ``cls(**settings)``).
"""

from __future__ import annotations

from .detectors import BandDetector, DistanceOverlapDetector, ErrorOverlapDetector
from .paper import PaperChain
from .physics import PhysicsPrognoser
from .stages import AbstractDetector, AbstractPrognoser

__all__ = ["DETECTORS", "PROGNOSERS", "register_detector", "register_prognoser"]

DETECTORS: dict[str, type[AbstractDetector]] = {
    BandDetector.name: BandDetector,
    ErrorOverlapDetector.name: ErrorOverlapDetector,
    DistanceOverlapDetector.name: DistanceOverlapDetector,
}

PROGNOSERS: dict[str, type[AbstractPrognoser]] = {
    PaperChain.name: PaperChain,
    PhysicsPrognoser.name: PhysicsPrognoser,
}


def _register(table: dict, base: type, cls: type) -> type:
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise TypeError(f"{cls!r} is not a subclass of {base.__name__}")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise TypeError(f"{cls.__name__} needs a class attribute name (a non-empty string)")
    if name in table and table[name] is not cls:
        raise ValueError(f"a {base.__name__[8:].lower()} named {name!r} is already registered ({table[name].__name__})")
    table[name] = cls
    return cls


def register_detector(cls: type[AbstractDetector]) -> type[AbstractDetector]:
    """Make a detector class available by its ``name`` (usable as a class decorator)."""
    return _register(DETECTORS, AbstractDetector, cls)


def register_prognoser(cls: type[AbstractPrognoser]) -> type[AbstractPrognoser]:
    """Make a prognoser class available by its ``name`` (usable as a class decorator)."""
    return _register(PROGNOSERS, AbstractPrognoser, cls)
