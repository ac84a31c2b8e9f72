"""The command line can tell when numba compiles (a fresh install's first run) and for how long."""

from __future__ import annotations

from numba import njit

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
