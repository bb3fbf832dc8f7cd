"""Array lengths rounded up to a power of two, so that data sets of nearby sizes share one compiled program.

A jitted function compiles once per input shape; the PHM stages see data of a different length in
every fold and unit (points per life, units per fold, candidates per refit). Padded to `bucket`
lengths, with the padding masked out, they reuse a few programs instead of compiling one each.
"""

from __future__ import annotations

__all__ = ["bucket"]


def bucket(n: int, floor: int = 1) -> int:
    """The least power of two ≥ ``n`` and ≥ ``floor``; ``floor`` itself where it is larger (a floor that
    is not a power of two is returned as it is)."""
    return max(int(floor), 1 << max(0, int(n) - 1).bit_length())
