"""The store of finished runs that ``sweep``, ``size`` and ``compare`` share, and the
workers that fill it.

Each finished run is one JSON record ``DIR/runs/NAME.json``, written at once through
a temporary file and a rename (a run is recorded whole or not at all)::

    {"format": "fleet-sim run", "version": 1,
     "key": {...},            what the run is (grid values, fleet size, policy, seed, ...)
     "fingerprint": "...",    what produced it (see fingerprint)
     "row": {...},            its results
     "checksum": "..."}       SHA-256 of the canonical JSON of key, fingerprint and row

A study that starts again reuses a record only when its fingerprint is the one the
run would have now and its checksum matches; a record of an older scenario, seed or
fleet-sim version is recomputed (and counted), a truncated, edited or foreign file
is named in a warning and recomputed.

Runs are computed in local worker processes or on a Dask scheduler. Local workers
die with the process that started them: each asks the kernel for ``SIGKILL`` when
its parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``), and a watcher thread in it
polls ``os.getppid()`` for systems without that call.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time
from contextlib import contextmanager
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from . import __version__
from .errors import InputError

__all__ = ["Job", "RunStore", "Tally", "canonical_json", "fingerprint", "progress_bar"]

FORMAT = "fleet-sim run"
VERSION = 1
PARENT_POLL_S = 0.5
"""How often a worker's watcher thread checks that its parent is alive (s)."""
PR_SET_PDEATHSIG = 1
SIGKILL = 9


def canonical_json(value: Any) -> str:
    """``value`` as canonical JSON: sorted keys, no spaces, ASCII, exact floats."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=str)


def fingerprint(scenario_data: Mapping[str, Any], seed: int) -> str:
    """What a run depends on: the parsed scenario after its overrides, the seed it runs
    with and the fleet-sim version (SHA-256 of their canonical JSON, hex)."""
    text = canonical_json({"scenario": {**scenario_data, "seed": seed}, "fleet_sim": __version__})
    return hashlib.sha256(text.encode()).hexdigest()


def _checksum(key: Mapping, fp: str, row: Mapping) -> str:
    return hashlib.sha256(canonical_json({"key": key, "fingerprint": fp, "row": row}).encode()).hexdigest()


@dataclass(frozen=True)
class Job:
    """One run to have: its record's file name, key and fingerprint, and the arguments
    of the task that computes its row."""

    name: str
    key: dict
    fingerprint: str
    args: tuple


@dataclass
class Tally:
    """What a study found in its store: records reused, runs computed, and among these
    the records recomputed because they were stale (another fingerprint) or damaged."""

    reused: int = 0
    computed: int = 0
    stale: int = 0
    damaged: int = 0
    warnings: list[str] = field(default_factory=list)

    def sentence(self) -> str:
        """One line for the terminal and the report."""
        said = f"{self.reused} run(s) reused from earlier, {self.computed} computed"
        why = []
        if self.stale:
            why.append(f"{self.stale} recomputed because their scenario, seed or fleet-sim version changed")
        if self.damaged:
            why.append(f"{self.damaged} recomputed because their file was truncated, edited or foreign")
        return said + (f" ({'; '.join(why)})" if why else "")


class RunStore:
    """The records of ``folder`` (``DIR/runs``) and the workers that compute missing ones.

    Parameters
    ----------
    folder : Path
        Where the records are kept (created).
    task : callable
        ``task(*job.args) -> dict``, the row of one run; importable by the workers.
    workers : int, optional
        Local worker processes (default: all cores); 0 computes in this process.
    cluster : str, optional
        Address of a Dask scheduler to compute on instead.
    bar : tqdm-like, optional
        Progress bar advanced by one per run had.
    """

    def __init__(self, folder: Path, task: Callable[..., dict], *, workers: int | None = None,
                 cluster: str | None = None, bar=None):
        self.dir = Path(folder)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot keep runs in {self.dir}: {exc.strerror or exc}", key="--out") from None
        self.task = task
        self.workers = (os.cpu_count() or 1) if workers is None else workers
        self.cluster = cluster
        self.bar = bar
        self.tally = Tally()
        self._pool = None
        self._client = None

    # ---------------------------------------------------------------- records
    def path(self, job: Job) -> Path:
        return self.dir / f"{job.name}.json"

    def read(self, job: Job) -> dict | None:
        """The intact record of ``job``'s file, whatever run it holds; ``None`` when there
        is none or it is damaged (named in :attr:`tally`'s warnings)."""
        path = self.path(job)
        if not path.exists():
            return None
        try:
            record = json.loads(path.read_text())
            intact = (isinstance(record, dict) and record.get("format") == FORMAT
                      and record.get("version") == VERSION
                      and record.get("checksum") == _checksum(record["key"], record["fingerprint"], record["row"]))
        except (OSError, ValueError, KeyError, TypeError):
            intact = False
        if not intact:
            self.tally.damaged += 1
            self.tally.warnings.append(f"{path}: truncated, edited or not a fleet-sim run record; recomputed")
            return None
        return record

    def other_run(self, jobs: list[Job]) -> tuple[Job, dict] | None:
        """The first job whose file holds an intact record of another run (another key)."""
        for job in jobs:
            path = self.path(job)
            if path.exists():
                try:
                    record = json.loads(path.read_text())
                except (OSError, ValueError):
                    continue
                if isinstance(record, dict) and record.get("format") == FORMAT and "key" in record \
                        and record["key"] != job.key:
                    return job, record
        return None

    def _reusable(self, job: Job) -> dict | None:
        record = self.read(job)
        if record is None:
            return None
        if record["fingerprint"] != job.fingerprint:
            self.tally.stale += 1
            return None
        self.tally.reused += 1
        return record["row"]

    def save(self, job: Job, row: dict) -> None:
        """Record ``row`` as ``job``'s result (atomically)."""
        record = {"format": FORMAT, "version": VERSION, "key": job.key, "fingerprint": job.fingerprint,
                  "row": row, "checksum": _checksum(job.key, job.fingerprint, row)}
        target = self.path(job)
        if target.is_dir():
            raise InputError(f"{target} is a folder where a run record belongs; remove it", key="--out")
        tmp = target.with_name(f"{target.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(record))
        os.replace(tmp, target)

    # ------------------------------------------------------------------ runs
    def run(self, jobs: list[Job]) -> dict[str, dict]:
        """The row of every job (by name): reused records, the others computed together."""
        rows = {}
        todo = []
        for job in jobs:
            row = self._reusable(job)
            if row is None:
                todo.append(job)
            else:
                rows[job.name] = row
        if self.bar is not None:
            self.bar.total += len(jobs)
            self.bar.update(len(rows))
        for job, row in self._compute(todo):
            self.save(job, row)
            rows[job.name] = row
            self.tally.computed += 1
            if self.bar is not None:
                self.bar.update(1)
        return rows

    def _compute(self, jobs: list[Job]):
        """``(job, row)`` of every job, as they finish."""
        if not jobs:
            return
        if self.cluster is not None:
            from dask.distributed import as_completed as dask_completed

            futures = {self.client().submit(self.task, *job.args, pure=False): job for job in jobs}
            for fut in dask_completed(list(futures)):
                yield futures[fut], fut.result()
        elif self.workers == 0:
            for job in jobs:
                yield job, self.task(*job.args)
        else:
            futures = {self._local(len(jobs)).submit(self.task, *job.args): job for job in jobs}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()

    def _local(self, runs: int) -> ProcessPoolExecutor:
        """The pool of local workers, made on first use with at most ``runs`` processes."""
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=min(self.workers, runs), initializer=worker_init,
                                             initargs=(os.getpid(),))
        return self._pool

    def client(self):
        """The Dask client of :attr:`cluster` (connected on first use).

        Raises
        ------
        InputError
            On ``--cluster`` when Dask is not installed or the scheduler cannot be reached.
        """
        if self._client is None:
            try:
                from dask.distributed import Client
            except ImportError:
                raise InputError("needs Dask: pip install -e \".[dask]\"", key="--cluster") from None
            try:
                self._client = Client(self.cluster, timeout="10s")
            except (OSError, TimeoutError, ValueError, TypeError) as exc:
                raise InputError(f"cannot reach a Dask scheduler at {self.cluster!r}: {exc}",
                                 key="--cluster") from None
        return self._client

    def close(self) -> None:
        """Stop the workers (after an interrupt: the runs not started yet are dropped)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def __enter__(self) -> "RunStore":
        if self.cluster is not None:
            self.client()  # connect before anything runs
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextmanager
def progress_bar(enabled: bool, desc: str):
    """A tqdm bar of runs (total grown by :meth:`RunStore.run`), or ``None``; closed at the end."""
    if not enabled:
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(total=0, unit="run", desc=desc)
    try:
        yield bar
    finally:
        bar.close()


# ----------------------------------------------------------------------------
# Local workers
# ----------------------------------------------------------------------------
def worker_init(parent: int) -> None:
    """Set up a pool worker: one simulation each, no kernel threads on top of it, and
    death with the parent process ``parent`` (pid)."""
    import numba

    numba.set_num_threads(1)
    _die_with_parent(parent)


def _die_with_parent(parent: int) -> None:
    """Exit at once when the process ``parent`` is gone: the kernel's parent-death signal
    (Linux), and a watcher thread polling ``os.getppid()`` (everywhere)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the watcher alone
        pass
    if os.getppid() != parent:  # the parent died before the signal was set up
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watcher", daemon=True).start()
