"""A campaign's checkpoints: what one holds, how it is saved, and how a resume reads it back.

A checkpoint (orbax, `ehsa_jax.io.save_checkpoint`) holds the campaign state (`FleetState`: the
per-aircraft keys, the flight index, fault states, usage and ``active`` mask), the fleet's
parameters, the fault models and the results of every flight so far (`payload`); it is saved every
``checkpoint_every`` flights (at the first chunk boundary at or past each multiple) and after the
last chunk, the newest ``checkpoint_keep`` kept. Under several processes it is one checkpoint in a
folder all processes reach, each writing the shards of its own devices, and it reads back in any
number of processes (one included).

A resume reads ``campaign.json`` (`read_meta`) and restores the newest intact step
(`restore`, `ehsa_jax.io.restore_latest_intact`: a damaged step is named and skipped,
`ehsa_jax.io.CheckpointError` when none is intact) before anything is compiled. Every random number
of a flight comes from the state's keys, so a run restarted at a chunk boundary gives the dataset
of an uninterrupted one, bit for bit. **Older layouts**: checkpoints written before the results held
``usage_flight`` (their campaigns gave every flight its own usage track) restore with each flight
its own (`_restore_without_usage_flight`).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from .. import io


def payload(state, fleet, models, results) -> dict:
    """What a checkpoint holds (no entry for absent fault models or results)."""
    d = dict(state=state, fleet=fleet)
    if models is not None:
        d["models"] = models
    if results is not None:
        d["results"] = results
    return d


def zeros_like_results(out_info, n_flights: int):
    """Zero host arrays of results for ``n_flights`` flights, shaped from one chunk's output
    (``jax.eval_shape`` of the chunk step: leaves ``(A, C, ...)`` → ``(A, n_flights, ...)``, the
    flight index ``(C,)`` → ``(n_flights,)``)."""

    def z(sd):
        if sd.ndim == 1:  # the flight index (C,)
            return np.zeros((n_flights,), sd.dtype)
        return np.zeros((sd.shape[0], n_flights) + sd.shape[2:], sd.dtype)

    return jax.tree.map(z, out_info)


def concat(parts):
    """Results of consecutive chunks joined along the flight axis."""
    if len(parts) == 1:
        return parts[0]
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=0 if xs[0].ndim == 1 else 1), *parts)


def read_meta(meta: Path) -> dict:
    """``campaign.json``, validated: a JSON object with a ``config`` string (`CheckpointError` otherwise)."""
    if not meta.exists():
        raise io.CheckpointError(f"{meta}: missing; it records the configuration the checkpoints belong to, "
                                 "so they cannot be resumed without it")
    try:
        saved = json.loads(meta.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise io.CheckpointError(f"{meta}: not valid JSON ({err}); cannot tell which configuration the "
                                 "checkpoints belong to") from None
    if not isinstance(saved, dict) or not isinstance(saved.get("config"), str):
        raise io.CheckpointError(f"{meta}: expected an object with a 'config' string, got {str(saved)[:200]!r}")
    try:
        json.loads(saved["config"])
    except json.JSONDecodeError as err:
        raise io.CheckpointError(f"{meta}: its 'config' is not valid JSON ({err})") from None
    return saved


def write_meta(meta: Path, identity: str, name: str, chunk: int) -> None:
    """Write ``campaign.json`` (atomically): the campaign's identity, its name and its chunk."""
    io.atomic_write_text(meta, json.dumps(dict(config=identity, campaign=name, chunk=chunk), indent=1))


def restore(ckpt: Path, like: dict, out_info):
    """The newest intact checkpoint of ``ckpt``, in the structure of ``like`` (`payload` without
    results) with the results of one chunk's shapes ``out_info`` (`zeros_like_results`), or in the
    older layouts (module doc).

    **Returns:** ``(step, tree, skipped)`` as `ehsa_jax.io.restore_latest_intact`.
    **Raises:** `ehsa_jax.io.CheckpointError` naming every damaged step, when none is intact.
    """

    def like_at(step):
        return dict(like, results=zeros_like_results(out_info, step))

    def check(step, tree):
        if int(tree["state"].flight) != step or tree["results"]["flight"].shape[0] != step:
            raise ValueError(f"holds flight {int(tree['state'].flight)}, not {step}")

    try:
        return io.restore_latest_intact(ckpt, like_at, check=check)
    except io.CheckpointError as err:
        try:
            return _restore_without_usage_flight(ckpt, like_at, check)
        except io.CheckpointError:
            raise err from None  # not an older layout either: the first reasons are the ones to read


def _restore_without_usage_flight(ckpt, like_at, check):
    """Restore checkpoints written before the results held ``usage_flight``: their campaigns gave
    every flight its own usage track (``usage_every`` did not exist), so it is the flight index."""

    def older(step):
        like = like_at(step)
        return dict(like, results={k: v for k, v in like["results"].items() if k != "usage_flight"})

    done, got, skipped = io.restore_latest_intact(ckpt, older, check=check)
    res = dict(got["results"])
    flight = np.asarray(res["flight"])
    n_a = np.asarray(res["active"]).shape[0]
    res["usage_flight"] = np.broadcast_to(flight[None], (n_a, flight.shape[0])).astype(flight.dtype)
    return done, dict(got, results=res), skipped
