"""Figures drawn on several cores (:mod:`fleet_sim.figwriter`): the same files as on one,
errors raised in the caller, nothing left running."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

import fleet_sim
from fleet_sim.figwriter import FigureWriter
from fleet_sim.plots import new_figure

ROOT = Path(__file__).resolve().parents[1]
FORKS = "fork" in __import__("multiprocessing").get_all_start_methods()


def _line_figure():
    fig = new_figure(3.0, 2.0)
    fig.add_subplot().plot([0.0, 1.0, 0.5])
    return fig


def test_the_outputs_are_the_same_for_any_number_of_workers(tmp_path):
    text = (ROOT / "scenarios" / "fleet-30-shared.toml").read_text().replace("duration = 30.0", "duration = 2.0")
    path = tmp_path / "shared.toml"
    path.write_text(text)
    result = fleet_sim.run(fleet_sim.load(path), progress=False)
    one, three = tmp_path / "one", tmp_path / "three"
    result.save(one, workers=1)
    result.save(three, workers=3)
    names = sorted(p.name for p in one.iterdir() if p.name != "metadata.json")
    assert {"channel.png", "timeseries.png", "trajectory.png", "timeline.png", "gauge.png"} <= set(names)
    assert names == sorted(p.name for p in three.iterdir() if p.name != "metadata.json")
    for name in names:
        assert (one / name).read_bytes() == (three / name).read_bytes(), name


@pytest.mark.skipif(not FORKS, reason="workers are forked processes")
def test_an_error_in_a_worker_is_raised_here_and_the_other_figures_are_written(tmp_path):
    parent = os.getpid()

    def failing_in_a_worker():
        if os.getpid() != parent:
            raise ValueError("no data to draw")
        return _line_figure()

    jobs = [(_line_figure, tmp_path / "a.png"), (failing_in_a_worker, tmp_path / "b.png"),
            (_line_figure, tmp_path / "c.png")]
    writer = FigureWriter(jobs, workers=2)
    with pytest.raises(ValueError, match="no data to draw") as caught:
        with writer:
            deadline = time.monotonic() + 60
            while writer._next.value < len(jobs) and time.monotonic() < deadline:  # the worker takes them all
                time.sleep(0.01)
    assert any("b.png" in note for note in caught.value.__notes__)
    assert (tmp_path / "a.png").stat().st_size > 0 and (tmp_path / "c.png").stat().st_size > 0
    assert not (tmp_path / "b.png").exists()


def test_an_error_in_this_process_is_raised_after_the_other_figures(tmp_path):
    def failing():
        raise ValueError("no data to draw")

    jobs = [(failing, tmp_path / "a.png"), (_line_figure, tmp_path / "b.png")]
    with pytest.raises(ValueError, match="no data to draw") as caught:
        with FigureWriter(jobs, workers=1):
            pass
    assert any("a.png" in note for note in caught.value.__notes__)
    assert (tmp_path / "b.png").stat().st_size > 0


@pytest.mark.skipif(not FORKS, reason="workers are forked processes")
def test_an_error_of_the_block_stops_the_workers_and_goes_on(tmp_path):
    jobs = [(_line_figure, tmp_path / f"{i}.png") for i in range(4)]
    writer = FigureWriter(jobs, workers=3)
    with pytest.raises(KeyError, match="the tables failed"):
        with writer:
            raise KeyError("the tables failed")
    assert len(writer._children) == 2
    assert not any(child.is_alive() for child, _ in writer._children)


def test_workers_are_capped_by_the_jobs():
    assert FigureWriter([(_line_figure, Path("x.png"))], workers=8).workers == 1
    assert FigureWriter([], workers=8).workers == 1


@pytest.mark.skipif(not FORKS, reason="workers are forked processes")
def test_what_is_buffered_before_the_workers_is_written_once(tmp_path):
    """Output still buffered in this process when the workers are forked is not written
    again by them (a pipe is block-buffered; multiprocessing flushes the standard streams
    before it forks)."""
    import subprocess
    import sys

    code = ("import sys; from pathlib import Path; from fleet_sim.figwriter import FigureWriter; "
            "from tests.test_figwriter import _line_figure; "
            "print('before', end=''); "
            f"jobs = [(_line_figure, Path({str(tmp_path)!r}) / f'{{i}}.png') for i in range(3)]\n"
            "with FigureWriter(jobs, workers=3): pass\n"
            "print(' after')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300,
                         env={**os.environ, "PYTHONUNBUFFERED": ""})
    assert out.returncode == 0, out.stderr
    assert out.stdout == "before after\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0.png", "1.png", "2.png"]
