"""Writing a run's figures on several cores.

Drawing the figures of a run (matplotlib's layout, Agg rendering and PNG encoding)
takes longer than writing its tables: about 2 s of the 6 s that ``fleet-sim run
scenarios/fleet-30-shared.toml`` takes on the 2-core benchmark machine, on one core,
while the other core has nothing to do. :class:`FigureWriter` draws them in forked
worker processes while the caller writes the tables, and in the calling process
once those are written. A forked worker shares the run's arrays with its parent
(copy on write), so nothing is pickled; each figure is drawn by the same code as
in one process and its file is the same, byte for byte.

Workers are forked only where the platform forks (Linux; elsewhere, and with
``workers=1``, every figure is drawn in the calling process) and only from the
command line by default: a library call (:meth:`fleet_sim.api.Result.save`) may run
inside a process (a notebook's kernel, a Dask worker) whose threads a fork would
not carry. An error while drawing a figure is raised in the calling process, with
the file it was drawing in a note; the other figures are still written.
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
from pathlib import Path
from typing import Callable, Sequence

__all__ = ["FigureWriter", "usable_cores"]

Job = tuple[Callable[[], object], Path]
"""``(draw, path)``: ``draw()`` returns the figure that :func:`fleet_sim.plots.save_figure`
writes to ``path``."""


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform tells it)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _draw(job: Job) -> None:
    from .plots import save_figure

    draw, path = job
    save_figure(draw(), path)


class FigureWriter:
    """Writes figures by the end of a ``with`` block.

    Parameters
    ----------
    jobs : sequence of (callable, Path)
        ``(draw, path)`` pairs: ``draw()`` returns the figure to write to ``path``
        (drawn only then, in whichever process takes the job).
    workers : int
        Processes drawing at once, the calling one included (1: all in the calling
        process, at the end of the block).

    On entering, ``workers - 1`` processes are forked (at most one fewer than the
    jobs); they take the jobs in order, one at a time, while the block runs. On
    leaving, the calling process takes the jobs left, waits for the workers, and
    raises the first error of any job (the other figures are written). If the block
    itself raises, the workers are stopped and its error goes on.
    """

    def __init__(self, jobs: Sequence[Job], workers: int = 1):
        self.jobs = list(jobs)
        self.workers = max(1, min(int(workers), len(self.jobs)))
        self._next = None  # the next job to take: shared with the workers, once forked
        self._alone = 0  # the same without workers
        self._children: list = []

    def __enter__(self) -> "FigureWriter":
        if self.workers > 1 and "fork" in multiprocessing.get_all_start_methods():
            ctx = multiprocessing.get_context("fork")
            self._next = ctx.Value("i", 0)
            for _ in range(self.workers - 1):
                reader, writer = ctx.Pipe(duplex=False)
                child = ctx.Process(target=self._work, args=(writer,), daemon=True)
                child.start()
                writer.close()
                self._children.append((child, reader))
        return self

    def _take(self) -> int | None:
        """The index of the next job nobody has taken, or ``None``."""
        if self._next is None:
            i, self._alone = self._alone, self._alone + 1
            return i if i < len(self.jobs) else None
        with self._next.get_lock():
            i = self._next.value
            if i >= len(self.jobs):
                return None
            self._next.value = i + 1
        return i

    def _work(self, pipe) -> None:
        """A worker's loop: take jobs until none is left; report each failure."""
        while (i := self._take()) is not None:
            try:
                _draw(self.jobs[i])
            except BaseException as exc:  # reported to the parent, which raises it
                exc.add_note(f"while drawing {self.jobs[i][1]}")
                try:
                    pipe.send(exc)
                except Exception:  # it cannot be pickled: its traceback as text
                    pipe.send(RuntimeError("".join(traceback.format_exception(exc))))
        pipe.close()

    def __exit__(self, kind, exc, tb) -> None:
        if kind is not None:  # the block failed: stop drawing, let its error go on
            for child, reader in self._children:
                child.terminate()
                child.join()
                reader.close()
            return
        errors: list[BaseException] = []
        while (i := self._take()) is not None:
            try:
                _draw(self.jobs[i])
            except Exception as exc:
                exc.add_note(f"while drawing {self.jobs[i][1]}")
                errors.append(exc)
        for child, reader in self._children:
            try:
                while True:
                    errors.append(reader.recv())
            except EOFError:
                pass
            reader.close()
            child.join()
            if child.exitcode != 0 and not errors:
                errors.append(RuntimeError(f"a figure worker process ended with status {child.exitcode}"))
        if errors:
            raise errors[0]
