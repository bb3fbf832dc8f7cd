"""matplotlib with the non-interactive Agg backend: every figure of the package is written to a file."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plt", "save"]


def save(fig, path, **kw) -> None:
    """Write ``fig`` to ``path`` atomically (`ehsa_jax.io.atomic_write`; the format from the suffix,
    ``kw`` to ``savefig``) and close it."""
    from ..io import atomic_write

    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, **kw))
    finally:
        plt.close(fig)
