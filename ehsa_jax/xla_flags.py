r"""XLA options the package sets in ``XLA_FLAGS`` before JAX starts its CPU backend.

**Small-loop hoisting.** XLA:CPU runs a compiled program as a sequence of *thunks*, one per fused
kernel, each dispatched at a cost of ≈ 60 ns here (docs/design.md "Scale"). A tick of one pair
is ≈ 835 thunks (78 per Heun substep), so at batch 1 the dispatch, not the arithmetic, sets the
speed. XLA's ``SmallWhileLoopHoistingPass`` instead compiles a ``while`` loop whose body touches
fewer bytes than ``xla_cpu_small_while_loop_byte_threshold`` (default 1,024) into *one* kernel,
with no dispatch inside it; its own limits (≤ 64 kernels over more than 16 elements, ≤ 512 kernels,
≤ 8,192 fused instructions) keep large loops out, so a batch of hundreds of pairs runs as before.
The simulator's substep and tick loops touch more than that at batch 1, so XLA's default leaves
them thunk by thunk. `THRESHOLD_BYTES` = 1e6 hoists all four loops of `simulate_batch` (substeps,
ticks, the two of the sensor noise) up to batch 10 and only the two noise loops at batch 100 to
1,000; the particle filter's loops for 1,000 particles, not for 10,000. A hoisted
kernel runs serially on one thread, which does not pay for large arrays: at 1e9, which also
hoists the filter's loops over 10,000–100,000 particles, those ran ≈ 40 % slower.

Measured (`experiments/benchmark.py` section ``simulator``, float32, idle machine, against XLA's
default in a child process of the same run, medians of three runs): `simulate_batch` of one pair
13.4 → 74.6 × real time (ratio 6.5; single runs 69–110 against 11–14), of ten pairs ratio 3.2;
at batch 1,000 0.91 (0.54–1.0, inside the ±50 % that this machine's figures scatter by between
runs at that size). At 1e9 the campaign's chunks (10 aircraft × 10 flights: usage phase, checks,
windows) were unchanged within ±10 %. Particle filter (section ``particle_filter``, one run
each): best case 1.71e8 → 1.93e8 particle-steps/s, 1,000 particles of one unit 2.6e7 → 6.2e7.
The results differ from the thunk-by-thunk program by rounding only (the same HLO compiled into
one kernel; float64 pair states agree to ≈ 4e-15 relative).

**CPU only.** The option is XLA:CPU's: the GPU and TPU compilers read no ``xla_cpu_*`` option,
and XLA hands LLVM only the keys of ``--xla_backend_extra_options`` that do not start with
``xla_``, so on an accelerator it changes nothing. It is not set at all where the environment
says that JAX runs on another backend (`cpu_backend`: ``JAX_PLATFORMS``, or the older
``JAX_PLATFORM_NAME``, naming another platform first); where JAX picks a GPU by itself, the flag is
set and left to XLA:CPU (docs/design.md, "On a GPU").

The option is set once, when `ehsa_jax` is imported, and only if nothing in ``XLA_FLAGS`` names
it already: a user's own ``xla_cpu_small_while_loop_byte_threshold`` (for example ``=1024``, XLA's
default) always wins, and ``EHSA_JAX_XLA_DEFAULTS=0`` in the environment leaves ``XLA_FLAGS``
untouched. It takes effect only if the CPU backend has not started yet (XLA reads ``XLA_FLAGS``
once, at the first device query or computation), so import `ehsa_jax` before running anything
with JAX, as the command line does.
"""

from __future__ import annotations

import os
import re
from typing import MutableMapping

THRESHOLD_BYTES = 1_000_000
"""``xla_cpu_small_while_loop_byte_threshold`` the package sets [bytes] (module doc)."""

OPT_OUT = "EHSA_JAX_XLA_DEFAULTS"
"""Environment variable: ``0`` keeps ``XLA_FLAGS`` as the user set it."""

_OPTION = "xla_cpu_small_while_loop_byte_threshold"
_EXTRA = re.compile(r"--xla_backend_extra_options=(\S*)")


def with_loop_hoisting(flags: str, threshold: int = THRESHOLD_BYTES) -> str:
    """``flags`` (an ``XLA_FLAGS`` string) with the small-loop hoisting threshold added (module doc).

    Unchanged when ``flags`` already names the option; appended to an existing
    ``--xla_backend_extra_options`` list (comma separated ``key=value``) if there is one, else added
    as that flag.
    """
    if _OPTION in flags:
        return flags
    entry = f"{_OPTION}={int(threshold)}"
    m = _EXTRA.search(flags)
    if m:
        value = f"{m.group(1)},{entry}" if m.group(1) else entry
        return flags[:m.start()] + f"--xla_backend_extra_options={value}" + flags[m.end():]
    return f"{flags} --xla_backend_extra_options={entry}".strip()


def with_device_count(flags: str, n: int) -> str:
    """``flags`` with ``--xla_force_host_platform_device_count=n`` added unless it sets a count already."""
    if "xla_force_host_platform_device_count" in flags:
        return flags
    return f"{flags} --xla_force_host_platform_device_count={int(n)}".strip()


def cpu_backend(environ: MutableMapping[str, str]) -> bool:
    """Whether JAX may run this process on its CPU backend, as far as the environment says before
    JAX starts: ``JAX_PLATFORMS`` (else ``JAX_PLATFORM_NAME``) unset, or naming ``cpu`` first."""
    platforms = (environ.get("JAX_PLATFORMS") or environ.get("JAX_PLATFORM_NAME") or "").strip()
    return not platforms or platforms.split(",")[0].strip().lower() == "cpu"


def configure(environ: MutableMapping[str, str] | None = None) -> bool:
    """Set the package's XLA options in ``environ`` (default `os.environ`) unless opted out or the
    environment selects another backend than the CPU (`cpu_backend`).

    **Returns:** whether ``XLA_FLAGS`` changed.
    """
    env = os.environ if environ is None else environ
    if env.get(OPT_OUT, "1").strip().lower() in ("0", "false", "no", "off") or not cpu_backend(env):
        return False
    old = env.get("XLA_FLAGS", "")
    new = with_loop_hoisting(old)
    if new != old:
        env["XLA_FLAGS"] = new
    return new != old
