"""The command line can tell when numba compiles (a fresh install's first run) and for how long."""

from __future__ import annotations

import os

import pytest
from numba import njit

from fleet_sim import cli
from fleet_sim.compiling import CompileWatch


def test_the_watch_sees_a_compilation_and_only_that():
    starts = []

    @njit(cache=False)
    def twice(x):
        return 2.0 * x

    with CompileWatch(on_start=lambda: starts.append(1)) as first:
        assert twice(1.5) == 3.0
    assert first.count >= 1 and first.seconds > 0 and starts == [1]
    with CompileWatch(on_start=lambda: starts.append(2)) as again:  # compiled already: nothing to see
        assert twice(2.0) == 4.0
    assert again.count == 0 and again.seconds == 0.0 and starts == [1]


def test_the_command_puts_waiting_threads_to_sleep_unless_told_otherwise(monkeypatch):
    """``fleet-sim`` sets OMP_WAIT_POLICY=PASSIVE and OPENBLAS_NUM_THREADS=1 before it runs,
    and keeps a value the user set."""
    seen = []
    monkeypatch.setattr(cli, "main", lambda: seen.append(
        (os.environ.get("OMP_WAIT_POLICY"), os.environ.get("OPENBLAS_NUM_THREADS"))) or 0)

    def leave(status):
        raise SystemExit(status)

    monkeypatch.setattr(cli.os, "_exit", leave)
    for name in ("OMP_WAIT_POLICY", "OPENBLAS_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(SystemExit):
        cli.entry()
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    with pytest.raises(SystemExit):
        cli.entry()
    assert seen == [("PASSIVE", "1"), ("ACTIVE", "2")]
