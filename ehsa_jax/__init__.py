"""ehsa_jax: a differentiable, vectorized fleet simulator and PHM system for EHSA pairs.

The public names, loaded on first use: ``import ehsa_jax`` imports neither JAX nor any module
of the package but `ehsa_jax.xla_flags`, so that the command line can set the XLA host device
count and the compilation cache before JAX starts (docs/design.md, "Package layout"). That module
adds the package's XLA options to ``XLA_FLAGS`` (small loops compiled into one kernel: one pair
simulates ≈ 6 × faster), unless ``XLA_FLAGS`` already names them or ``EHSA_JAX_XLA_DEFAULTS=0``.
``ehsa_jax.<name>`` and ``from ehsa_jax import <name>`` import the module that defines the name,
once.

Modules and subpackages (``ehsa_jax.fleet``, ``ehsa_jax.simulate``, ...) are reached as
attributes too, but are not re-exported names: ``ehsa_jax.simulate`` is the module, whose
functions `simulate` (one system) and `simulate_batch` (batch-last) integrate the pair;
``simulate_batch`` and ``SimResult`` are re-exported here.
"""

from __future__ import annotations

import importlib

from . import xla_flags as _xla_flags

_xla_flags.configure()

# name -> module (relative to this package) that defines it
_EXPORTS: dict[str, str] = {
    # configuration and parameters
    "ConfigError": "config",
    "load_pair": "config",
    "ActuatorParams": "params",
    "PairParams": "params",
    "astype": "params",
    "ParamPath": "paths",
    "nominal": "config",
    # inputs and simulation
    "PairInputs": "inputs",
    "constant_inputs": "inputs",
    "SimResult": "simulate",
    "SimState": "simulate",
    "simulate_batch": "simulate",
    "batch_mesh": "sharding",
    "shard_batch": "sharding",
    # scenario and fleet campaign
    "ScenarioSettings": "scenario",
    "sample_flight": "scenario",
    "CampaignConfig": "fleet",
    "CampaignResult": "fleet",
    "load_campaign": "fleet",
    "run_campaign": "fleet",
    "sample_fleet": "fleet",
    # fault models
    "AbstractFault": "faults",
    "FaultMode": "faults",
    "register_mode": "faults",
    "FaultState": "faults",
    "FaultModels": "faults",
    "sample_fault_models": "faults",
    "healthy_models": "faults",
    "fault_status": "faults",
    "SpringCrack": "faults",
    "MagnetDemagnetization": "faults",
    "JetPipeDistortion": "faults",
    "RodEndWear": "faults",
    # diagnostics
    "Baseline": "diagnostics",
    "fit_baseline": "diagnostics",
    "DetectionConfig": "diagnostics",
    "DetectionResult": "diagnostics",
    "detect": "diagnostics",
    "detect_batch": "diagnostics",
    "count_false_alarms": "diagnostics",
    "med_denoise": "diagnostics",
    "FaultClassifier": "diagnostics",
    "fit_classifier": "diagnostics",
    # datasets and checkpoints
    "Dataset": "io",
    "read_dataset": "io",
    "write_dataset": "io",
    # virtual rig
    "RigData": "rig",
    "RigFileError": "rig",
    "load_rig": "rig",
    "save_rig": "rig",
    # degradation models, prognosis, metrics
    "WindowedRLS": "phm.rls",
    "symbolic_regression": "phm.degradation",
    "HazardZone": "prognosis",
    "SIRParticleFilter": "prognosis",
    "predict_rul": "prognosis",
    "run_filter": "prognosis",
    "run_filter_batch": "prognosis",
    "prognostic_metrics": "phm.metrics",
    "prognostic_metrics_batch": "phm.metrics",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """Load an exported name, or a submodule, on first access (module doc)."""
    module = _EXPORTS.get(name)
    if module is not None:
        value = getattr(importlib.import_module(f".{module}", __name__), name)
    elif name.startswith("__"):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    else:
        try:
            value = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise  # a dependency of an existing module is missing: not an unknown name
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
