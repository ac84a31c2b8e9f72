"""fleet-sim's caches: offline designs (exact, keyed by everything a design depends on) and
the compiled kernels' folder (keyed by the code)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fleet_sim import cache, design_cache
from policies.model import AxisModel
from policies.sets import Sampling, design

DRAG = AxisModel.build([[0.0, 1.0], [0.0, -0.4]], [0.0, 1.0], 4.0, 1.5, scales=[1.0, 1.5])


def _equal(a, b) -> None:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        elif f.name not in ("model", "sampling"):
            assert x == y, f.name


def test_a_stored_design_equals_the_computed_one(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEET_SIM_CACHE", str(tmp_path))
    sampling = Sampling(period=0.02, latency=0.01, lost_frames=1)
    first = design_cache.cached_design(DRAG, sampling)
    assert len(list((tmp_path / "designs").glob("*.json"))) == 1
    again = design_cache.cached_design(DRAG, sampling)  # read back from the file
    _equal(design(DRAG, sampling), again)
    _equal(first, again)
    design_cache.cached_design(DRAG, Sampling(period=0.01))  # another sampling: another entry
    other = AxisModel.build([[0.0, 1.0], [0.0, -0.5]], [0.0, 1.0], 4.0, 1.5, scales=[1.0, 1.5])
    design_cache.cached_design(other, sampling)  # another model: another entry
    assert len(list((tmp_path / "designs").glob("*.json"))) == 3


def test_a_damaged_entry_is_recomputed(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEET_SIM_CACHE", str(tmp_path))
    sampling = Sampling(period=0.02)
    design_cache.cached_design(DRAG, sampling)
    (entry,) = (tmp_path / "designs").glob("*.json")
    entry.write_text('{"t_max": ')  # truncated
    _equal(design(DRAG, sampling), design_cache.cached_design(DRAG, sampling))
    assert entry.read_text().startswith("{") and entry.stat().st_size > 20


@pytest.mark.parametrize("value", ["off", "0"])
def test_the_store_can_be_turned_off(value, monkeypatch):
    monkeypatch.setenv("FLEET_SIM_CACHE", value)
    assert design_cache.cache_folder() is None


def _numba_dir(env: dict) -> str:
    import os
    import subprocess
    import sys

    code = "import os, fleet_sim; print(os.environ.get('NUMBA_CACHE_DIR', ''))"
    full = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    full.update(env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=full,
                          check=True).stdout.strip()


def test_compiled_kernels_are_kept_under_a_hash_of_the_code(tmp_path):
    """numba keys a cached kernel by its own file only; the kernels' folder is named by
    a hash of all the sources, so a change anywhere compiles afresh. Old folders go."""
    import os
    import time

    for k in range(6):  # folders of older code, the oldest first
        old = tmp_path / "numba" / f"old{k}"
        old.mkdir(parents=True)
        os.utime(old, (time.time() - 1000 + k, time.time() - 1000 + k))
    folder = _numba_dir({"FLEET_SIM_CACHE": str(tmp_path)})
    assert folder.startswith(str(tmp_path / "numba")) and len(os.path.basename(folder)) == 16
    kept = sorted(p.name for p in (tmp_path / "numba").iterdir())
    assert len(kept) == cache.KEEP and os.path.basename(folder) in kept
    assert {"old5", "old4", "old3"} <= set(kept)  # the newest of the old ones stay
    assert _numba_dir({"FLEET_SIM_CACHE": "off"}) == ""
