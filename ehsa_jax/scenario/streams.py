"""The random stream of the scenario: threefry-2x32 in JAX's non-partitionable layout.

Every scenario function that draws (flight plans, usage tracks, turbulence, pressures, command
events, windows, pre-flight checks) traces its draws under ``jax.threefry_partitionable(False)``
(`scenario_stream`), whatever the caller's setting. Both layouts are the same counter-based
generator with the same statistics; they differ in how the counters of an output array are laid
out. The partitionable layout (JAX's default) lets a sharded array be drawn shard by shard, which
the scenario never needs (its draws are per aircraft, and the aircraft axis is what is sharded),
and it is slow under `jax.vmap` over keys on the CPU. Measured on this project's 2-core machine
(one device, load 1.3–1.6 while measuring: indicative): 950,000 bits per key for 3 keys vmapped,
145 ms against 25 ms in the non-partitionable layout (14–20 ms for one key in either); one 5-h
flight of the paper's scenario for 3 aircraft (`sample_flight` vmapped) 947 ms against 560 ms, and
with the rod-end usage measure (the backlash campaign's usage phase) 972 ms against 769 ms. In the
campaign as it runs on 2 CPU devices (2 aircraft per device) the gain is small: a sparse chunk of
the backlash campaign (3 aircraft × 40 flights) took 55.5 s against 56.7 s (medians of 3 chunks,
load 0.5–0.6 at the start). The stream is deterministic by key, and the same batched (vmap) or not.
"""

from __future__ import annotations

import functools

import jax


def scenario_stream(fn):
    """``fn`` with its random draws traced in the non-partitionable threefry layout (module doc)."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.threefry_partitionable(False):
            return fn(*args, **kwargs)

    return wrapped
