"""What a campaign folder must match to be resumed: the identity of a campaign in ``campaign.json``.

``OUT/campaign.json`` is ``{"config": <identity>, "campaign": <name>}``.
The identity (`_identity`) is everything that decides the campaign's flights and nothing else: the
configuration without the checkpoint settings, the pair and the tolerance bands by content (a
digest of the nominal parameters, the bands), not by the paths that name them, so an edited pair
file is refused and a moved one resumes. The healthy campaign leaves out the ``[faults]`` tables
and the fault campaigns (it flies none), so adding or changing a fault campaign keeps a finished
healthy fleet; a fault campaign keeps the ``[faults]`` tables, its own entry and its index in the
list (its fault models are drawn from ``fold_in(key(seed), FAULT_KEY + index)``,
`ehsa_jax.fleet.laws.fault_models`), not the other campaigns' entries, and the critical sizes its
carriers got from their own valves (`unit_critical_identity`; absent where they are constants of
the configuration).

A folder written before the identity held the pair and the bands by value carries the whole
configuration file (`_legacy_identity`); it still resumes where it matches, though an edit of its
pair file is not caught for it, and it is not accepted for a campaign whose carriers have critical
sizes of their own (it was flown with constant ones).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

import jax
import numpy as np

from ..params import PairParams
from .config import CampaignConfig, FaultCampaign

_CHECKPOINT_KEYS = ("checkpoint_every", "checkpoint_keep")


def _pair_digest(nominal: PairParams) -> str:
    """SHA-256 of the nominal pair's parameter values (dtype, shape and bytes of every leaf)."""
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(nominal):
        a = np.asarray(leaf)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def unit_critical_identity(fc: FaultCampaign | None, models) -> dict:
    """The per-unit critical sizes of a fault campaign's carriers (`ehsa_jax.fleet.laws.fault_models`),
    by mode, for its identity: computed from the units' parameters rather than read from the
    configuration, they decide when its aircraft fail (empty where every mode's critical size is a
    constant). Four significant digits: computed in float64 where JAX has it and in float32 where
    not, the sizes agree to ≈ 1e-6, which the identity must not tell apart."""
    out = {}
    if fc is None or models is None:
        return out
    for m in fc.spec.modes:
        if m.name in fc.modes and m.critical_source == "unit":
            mode = getattr(models, m.name)
            present = np.asarray(mode.present)
            out[m.name] = [f"{float(v):.4g}" for v in np.asarray(mode.critical)[present]]
    return out


def _identity(cfg: CampaignConfig, fc: FaultCampaign | None = None, nominal: PairParams | None = None,
              models=None) -> str:
    """What must match for a resume: everything that decides this campaign's flights, and nothing
    else (module doc): the configuration (chunking included) without the checkpoint settings, the
    pair and the tolerance bands by content, the fault campaign's entry and index and its carriers'
    own critical sizes."""
    src = json.loads(cfg.source) if cfg.source else {}
    camp = src.get("campaign", {})
    for k in (*_CHECKPOINT_KEYS, "pair", "tolerances"):
        camp.pop(k, None)
    faults = src.pop("faults", {})
    campaign = None
    if fc is not None:
        src["faults"] = {k: v for k, v in faults.items() if k != "campaign"}
        campaign = dict(fc.identity(), index=cfg.faults.index(fc))
    d = dict(source=src, aircraft=cfg.aircraft, flights=cfg.flights, seed=cfg.seed, chunk=cfg.chunk, dtype=cfg.dtype,
             warmup_s=cfg.warmup_s, spreads=[dataclasses.astuple(b) for b in cfg.spreads],
             pair=None if nominal is None else _pair_digest(nominal), campaign=campaign)
    crit = unit_critical_identity(fc, models)
    if crit:
        d["campaign"]["unit_critical"] = crit
    return json.dumps(d, sort_keys=True, default=str)


def _legacy_identity(cfg: CampaignConfig, fc: FaultCampaign | None = None) -> str:
    """The identity that folders written before `_identity` held the pair and the tolerance bands
    carry: the whole configuration file as parsed (the pair and tolerance paths, every fault
    campaign) without the checkpoint settings. Such a folder still resumes when it matches; its
    pair file was not recorded, so an edit of that file is not caught for it."""
    src = json.loads(cfg.source) if cfg.source else {}
    for k in _CHECKPOINT_KEYS:
        src.get("campaign", {}).pop(k, None)
    d = dict(source=src, aircraft=cfg.aircraft, flights=cfg.flights, seed=cfg.seed, chunk=cfg.chunk,
             dtype=cfg.dtype, warmup_s=cfg.warmup_s, campaign=None if fc is None else fc.identity())
    return json.dumps(d, sort_keys=True)
