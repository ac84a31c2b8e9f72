"""Where fleet-sim keeps what it computes once: compiled kernels and offline designs.

``$FLEET_SIM_CACHE`` (or ``$XDG_CACHE_HOME/fleet-sim``, ``~/.cache/fleet-sim``) holds

* ``numba/<code hash>/``: numba's compiled kernels. numba keys a cached function
  by its own file's time stamp only, so a kernel that calls a function of another
  file (the engine's ticks call the planner and the link rules of
  :mod:`policies`) would be loaded stale after that other file changed. The folder
  is therefore named by a hash of every source file of ``fleet_sim`` and
  ``policies`` that defines kernels: changed kernel code compiles afresh, never runs
  stale. The last few
  folders are kept, older ones removed.
* ``designs/``: the offline designs (:mod:`fleet_sim.design_cache`).

``FLEET_SIM_CACHE=off`` keeps nothing of fleet-sim's own (numba then uses its
default place); a ``NUMBA_CACHE_DIR`` set by the user is left alone.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

__all__ = ["cache_root", "use_kernel_cache"]

KEEP = 4  # kernel folders kept (other checkouts or versions on the same machine)


def cache_root() -> Path | None:
    """The cache folder, or None when the user turned it off."""
    where = os.environ.get("FLEET_SIM_CACHE")
    if where is not None:
        return None if where.strip().lower() in ("off", "0", "no", "") else Path(where)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fleet-sim"


def _code_hash() -> str:
    """Hash of the source files that define compiled kernels (those that use njit)."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for package in (here, here.parent / "policies"):
        for path in sorted(package.glob("*.py")):
            text = path.read_bytes()
            if b"njit" in text:
                h.update(path.name.encode())
                h.update(text)
    return h.hexdigest()[:16]


def use_kernel_cache() -> None:
    """Point numba's cache at ``numba/<code hash>/`` under :func:`cache_root` (see the
    module docstring). Call before the kernels are defined."""
    root = cache_root()
    if root is None or os.environ.get("NUMBA_CACHE_DIR"):
        return
    folder = root / "numba" / _code_hash()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.utime(folder)  # the newest folder is the one in use
        others = sorted((p for p in folder.parent.iterdir() if p.is_dir() and p != folder),
                        key=lambda p: p.stat().st_mtime, reverse=True)
        for old in others[KEEP - 1:]:
            shutil.rmtree(old, ignore_errors=True)
    except OSError:
        return  # not writable: numba's default place
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    if "numba" in sys.modules:  # imported already: set its configuration too
        import numba

        numba.config.CACHE_DIR = str(folder)
