"""Offline designs kept on disk, so that a run does not recompute what an earlier one did.

An axis model's design (``policies.sets.design``: ``t_max``, ``t_off*`` and the
sampling margins) takes 0.1-0.5 s, more than many runs. It depends only on the
model, the sampling and the code of :mod:`policies`, so it is stored under a key
made of all three (a hash of the model's numbers, of the :class:`Sampling` and of
the source files of the ``policies`` package): a changed model, sampling or
policy code is computed afresh, never served stale. Values are stored exactly
(floats through ``repr``), so a design read back equals the one computed.

The folder is ``designs/`` in fleet-sim's cache (:mod:`fleet_sim.cache`);
``FLEET_SIM_CACHE=off`` turns the store off. A file that cannot be read is
recomputed and rewritten; writes are atomic.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

import policies
from policies.sets import Design, Sampling, design

from .cache import cache_root

__all__ = ["cached_design", "cache_folder"]


def cache_folder() -> Path | None:
    """Where designs are kept, or None when the store is off."""
    root = cache_root()
    return None if root is None else root / "designs"


@lru_cache(maxsize=1)
def _code_hash() -> str:
    """Hash of the source files of the ``policies`` package (the design's code)."""
    h = hashlib.sha256()
    for path in sorted(Path(policies.__file__).parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _key(model, sampling: Sampling) -> str:
    h = hashlib.sha256(_code_hash().encode())
    for a in (model.A, model.B):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    h.update(repr((float(model.umax), float(model.dmax), model.region.describe(),
                   dataclasses.astuple(sampling))).encode())
    return h.hexdigest()[:40]


_FIXED = ("model", "sampling")


def _encode(d: Design) -> dict:
    out = {}
    for f in dataclasses.fields(d):
        if f.name in _FIXED:
            continue
        v = getattr(d, f.name)
        out[f.name] = {"array": np.asarray(v).tolist()} if isinstance(v, np.ndarray) else v
    return out


def _decode(model, sampling: Sampling, data: dict) -> Design:
    values = {k: (np.asarray(v["array"], dtype=float) if isinstance(v, dict) and "array" in v else v)
              for k, v in data.items()}
    return Design(model=model, sampling=sampling, **values)


def cached_design(model, sampling: Sampling) -> Design:
    """``design(model, sampling)``, from the store when it holds it (then stored)."""
    folder = cache_folder()
    if folder is None:
        return design(model, sampling)
    path = folder / f"{_key(model, sampling)}.json"
    try:
        return _decode(model, sampling, json.loads(path.read_text()))
    except (OSError, ValueError, TypeError, KeyError):
        pass  # not there yet, or unreadable: compute it
    found = design(model, sampling)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(_encode(found)))
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only home: the design is still returned, just not kept
    return found
