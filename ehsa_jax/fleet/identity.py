"""What a campaign folder must match to be resumed: the identity of a campaign in ``campaign.json``.

``OUT/campaign.json`` is ``{"config": <identity>, "campaign": <name>, "chunk": <flights per chunk>}``.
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

**The chunk is not part of the identity**: it is an execution setting (a GPU runs longer chunks
than a CPU), recorded beside it as ``chunk``, and `ehsa_jax.fleet.schedule.check_resume_chunk`
says with which chunk a folder goes on. Identities are compared without their chunk entries
(`same_campaign`), so two more formats resume where they match:

| ``campaign.json`` written by | identity | chunk of the checkpoints |
|---|---|---|
| this version | `_identity` | ``chunk`` |
| the version with the chunk in the identity | `_identity` plus ``chunk``, ``source.campaign.chunk`` and the fault campaign's ``chunk`` | its ``chunk`` entries |
| the version before the pair and the bands were held by value | `_legacy_identity`: the whole configuration file (pair and tolerance paths, every fault campaign) | its ``chunk`` entries |

A folder of the oldest format recorded no pair: an edit of the pair file is not caught for it, and
it is not accepted for a campaign whose carriers have critical sizes of their own (it was flown with
constant ones).
"""

from __future__ import annotations

import copy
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
    else (module doc): the configuration without the chunk and the checkpoint settings, the pair
    and the tolerance bands by content, the fault campaign's entry and index and its carriers' own
    critical sizes."""
    src = json.loads(cfg.source) if cfg.source else {}
    camp = src.get("campaign", {})
    for k in (*_CHECKPOINT_KEYS, "pair", "tolerances", "chunk"):
        camp.pop(k, None)
    faults = src.pop("faults", {})
    campaign = None
    if fc is not None:
        src["faults"] = {k: v for k, v in faults.items() if k != "campaign"}
        campaign = dict(fc.identity(), index=cfg.faults.index(fc))
        campaign.pop("chunk")
    d = dict(source=src, aircraft=cfg.aircraft, flights=cfg.flights, seed=cfg.seed, dtype=cfg.dtype,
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


def _without_chunk(d: dict) -> dict:
    """An identity (parsed) without its chunk entries: the top-level ``chunk``, the configuration's
    ``campaign.chunk`` and each fault campaign's ``chunk``."""
    d = copy.deepcopy(d)
    d.pop("chunk", None)
    src = d.get("source") if isinstance(d.get("source"), dict) else {}
    if isinstance(src.get("campaign"), dict):
        src["campaign"].pop("chunk", None)
    entries = src.get("faults", {}).get("campaign", []) if isinstance(src.get("faults"), dict) else []
    for e in entries if isinstance(entries, list) else [entries]:
        if isinstance(e, dict):
            e.pop("chunk", None)
    if isinstance(d.get("campaign"), dict):
        d["campaign"].pop("chunk", None)
    return d


def same_campaign(saved: str, identity: str, legacy: str | None = None) -> bool:
    """Whether the identity ``saved`` (from ``campaign.json``, any format of the module doc) names
    the campaign whose identity is ``identity`` (`_identity`), or, where given, whose oldest-format
    identity is ``legacy`` (`_legacy_identity`): equal but for their chunk entries."""
    parsed = json.loads(saved)
    if not isinstance(parsed, dict):
        return False
    mine = _without_chunk(parsed)
    if mine == json.loads(identity):
        return True
    return legacy is not None and mine == _without_chunk(json.loads(legacy))


def saved_chunk(meta: dict, fc: FaultCampaign | None) -> int | None:
    """The chunk the checkpoints of ``campaign.json``'s content ``meta`` were flown in: its
    ``chunk`` entry, or, in the formats with the chunk in the identity, the fault campaign's own
    chunk or else the campaign's (None where neither is recorded)."""
    if isinstance(meta.get("chunk"), int):
        return meta["chunk"]
    d = json.loads(meta["config"])
    if not isinstance(d, dict):
        return None
    own = d.get("campaign") if fc is not None and isinstance(d.get("campaign"), dict) else {}
    chunk = own.get("chunk") or d.get("chunk")
    return chunk if isinstance(chunk, int) else None
