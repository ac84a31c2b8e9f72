"""What an output folder needs to be reproduced: the resolved scenario and the metadata.

Every command that writes a folder (``run``, ``compare``, ``sweep``, ``size``) leaves in
it ``scenario.toml``, the scenario as it was run (after overrides, with its name and
seed written out), which runs again to the same results, and ``metadata.json``:
fleet-sim's version and, when its source is a git checkout, the commit; the versions
of Python and of the libraries that shape the results; the command line, the seed,
the start time (UTC, ISO 8601) and the wall time (s).
"""

from __future__ import annotations

import copy
import json
import platform
import subprocess
import time
from datetime import datetime, timezone
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Mapping

import tomli_w

from . import __version__
from .tables import plain

__all__ = ["LIBRARIES", "Clock", "git_commit", "resolved_data", "versions", "write_metadata", "write_toml"]

LIBRARIES = ("numpy", "numba", "scipy", "pandas", "pymavlink")
"""The libraries whose versions a run's metadata records."""


def versions() -> dict[str, str | None]:
    """Versions of fleet-sim, Python and :data:`LIBRARIES` (``None``: not installed)."""
    found: dict[str, str | None] = {"fleet_sim": __version__, "python": platform.python_version()}
    for name in LIBRARIES:
        try:
            found[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            found[name] = None
    return found


def git_commit() -> dict | None:
    """``{"commit": HASH, "dirty": bool}`` of the git checkout that holds fleet-sim's
    source, or ``None`` (not a checkout, no git, or git failed)."""
    source = Path(__file__).resolve().parents[1]
    if not (source / ".git").exists():
        return None
    try:
        head = subprocess.run(["git", "-C", str(source), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "-C", str(source), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=10, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": head, "dirty": bool(status.strip())} if head else None


class Clock:
    """The start time of a command, for its metadata."""

    def __init__(self):
        self.started = datetime.now(timezone.utc)
        self._t0 = time.perf_counter()

    @property
    def wall_time(self) -> float:
        """Seconds since the start."""
        return time.perf_counter() - self._t0


def write_metadata(out: Path, clock: Clock, command: list[str] | None, seed: int | None,
                   **extra: Any) -> dict:
    """Write ``out/metadata.json`` (see the module docstring); returns what it holds.

    ``extra`` adds command-specific entries (e.g. the study of ``size``).
    """
    meta = {
        **versions(),
        "git": git_commit(),
        "command": command,
        "seed": seed,
        "started": clock.started.isoformat(timespec="seconds"),
        "wall_time_s": round(clock.wall_time, 3),
        **extra,
    }
    (out / "metadata.json").write_text(json.dumps(meta, indent=2, default=str) + "\n")
    return meta


def resolved_data(scenario, seed: int | None = None) -> dict:
    """The parsed scenario data of ``scenario`` as it runs: its overrides applied, its
    name written out (a default name would follow the file name), and ``seed`` when
    given."""
    data = copy.deepcopy(dict(scenario.source))
    data["name"] = scenario.name
    if seed is not None:
        data["seed"] = seed
    return data


def write_toml(path: Path, data: Mapping[str, Any], header: str = "") -> None:
    """Write ``data`` as TOML (comment lines ``header`` first); reads back equal."""
    comments = "".join(f"# {line}\n" for line in header.splitlines())
    path.write_text(comments + tomli_w.dumps(plain(data)))
