"""Noticing that numba compiles the simulation kernels (a fresh install's first run).

The kernels are compiled once and then loaded from numba's on-disk cache; the
first run of a fresh install pays for the compilation. :class:`CompileWatch`
listens to numba's compile events, so the command line can say when that happens
and how long it took. Library code never prints: the watcher calls back.
"""

from __future__ import annotations

import time
from typing import Callable

__all__ = ["CompileWatch"]


class CompileWatch:
    """Times numba compilations inside a ``with`` block.

    Parameters
    ----------
    on_start : callable, optional
        Called once, with no argument, when the first compilation begins.

    Attributes
    ----------
    seconds : float
        Wall time (s) from the first compilation's start to the last one's end.
    count : int
        Compiled functions (including the ones compiled inside others).
    """

    def __init__(self, on_start: Callable[[], None] | None = None):
        self.on_start = on_start
        self.count = 0
        self.seconds = 0.0
        self._first = None
        self._last = None
        self._listener = None

    def __enter__(self) -> "CompileWatch":
        from numba.core import event

        watch = self

        class _Listener(event.Listener):
            def on_start(self, ev):
                if watch._first is None:
                    watch._first = time.perf_counter()
                    if watch.on_start is not None:
                        watch.on_start()

            def on_end(self, ev):
                watch.count += 1
                watch._last = time.perf_counter()

        self._listener = _Listener()
        event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc) -> None:
        from numba.core import event

        event.unregister("numba:compile", self._listener)
        if self._first is not None and self._last is not None:
            self.seconds = self._last - self._first
