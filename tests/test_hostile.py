"""Hostile input: every bad file, value or flag ends in exit status 2 and one line on
stderr naming the file and the key, never in a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fleet_sim.cli import main
from policies.model import AxisModel, ModelError

ROOT = Path(__file__).resolve().parents[1]
PAPER = (ROOT / "scenarios" / "paper-example.toml").read_text()
FLEET = (ROOT / "scenarios" / "fleet-10.toml").read_text()


def changed(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new)


def refused(capsys, argv: list[str]) -> str:
    """Run the command line; assert exit status 2 and exactly one line on stderr; that line."""
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("fleet-sim: error: ")
    return err[0]


def write(tmp_path, name: str, content) -> Path:
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


# ----------------------------------------------------------------------------
# Files that are not TOML text
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("content, fragment", [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "binary file"),
    (PAPER.encode("utf-16"), "UTF-16"),
    (PAPER.replace("paper-example", "caf\xe9").encode("latin-1"), "not UTF-8"),
    ("x = " + "[" * 5000 + "]" * 5000 + "\n", "nested deeper"),
    ("[fleet]\nx = " + "[" * 40 + "1" + "]" * 40 + "\n", "nested deeper"),
    ("", "duration: is required"),
    ("x = 1" + "0" * 5000 + "\n", "not valid TOML"),
    (PAPER + "".join(f"[axes.a{i}]\nA = 1\n" for i in range(100)), "axes: holds 101 axis models"),
])
def test_file_that_is_not_a_scenario(tmp_path, capsys, content, fragment):
    path = write(tmp_path, "hostile.toml", content)
    line = refused(capsys, ["design", path])
    assert f"{path}: " in line and fragment in line


def test_utf8_with_byte_order_mark_is_read(tmp_path, capsys):
    path = write(tmp_path, "bom.toml", b"\xef\xbb\xbf" + PAPER.encode())
    assert main(["design", str(path)]) == 0


def test_unreadable_file(tmp_path, capsys, monkeypatch):
    """A file that cannot be read (permission) is named; as root, the refusal is simulated."""
    path = write(tmp_path, "locked.toml", PAPER)
    path.chmod(0)
    if os.geteuid() == 0:  # root reads anything: make the read itself fail
        def denied(self):
            raise PermissionError(13, "Permission denied", str(self))
        monkeypatch.setattr(Path, "read_bytes", denied)
    line = refused(capsys, ["design", path])
    assert f"{path}: cannot be read: permission denied" in line


def test_a_folder_and_a_device_are_not_files(tmp_path, capsys):
    assert "is a directory" in refused(capsys, ["design", tmp_path])
    assert "not a regular file" in refused(capsys, ["design", "/dev/null"])


# ----------------------------------------------------------------------------
# Values
# ----------------------------------------------------------------------------
A_PAPER = "A = [[1.0, 0.0], [0.0, 10.0]]"
HOSTILE = [
    # (old text, new text, key named, fragment of the message)
    ("alpha = 0.1", "scales = [1e-300, 1e-300]", "axes.paper.scales", "between 1e-100 and 1e+100"),
    ("alpha = 0.1", 'alpha = "0.1"', "axes.paper.alpha", "must be a number"),
    ("alpha = 0.1", "alpha = true", "axes.paper.alpha", "must be a number"),
    ("alpha = 0.1", 'scales = ["0.1", 0.1]', "axes.paper.scales", "numbers"),
    ("alpha = 0.1", "scales = [true, 0.1]", "axes.paper.scales", "numbers"),
    ("alpha = 0.1", "limits = [0.1, false]", "axes.paper.limits", "numbers"),
    ("alpha = 0.1", 'limits = "0.1"', "axes.paper.limits", "must be a number"),
    ("alpha = 0.1", "alpha = 1e100", "axes.paper.alpha", "W holds the whole"),
    ("umax = 1.0", 'umax = "1"', "axes.paper.umax", "must be a number"),
    ("umax = 1.0", "umax = 1e300", "axes.paper.umax", "magnitude"),
    ("dmax = 0.2", "dmax = 1e-300", "axes.paper.dmax", "magnitude"),
    (A_PAPER, "A = [[1e300, 0.0], [0.0, 1e301]]", "axes.paper.A", "magnitude"),
    (A_PAPER, 'A = [[1.0, 0.0], [0.0, "10"]]', "axes.paper.A", "array of numbers"),
    (A_PAPER, "A = [[1.0, 0.0], [0.0, true]]", "axes.paper.A", "array of numbers"),
    ("B = [1.0, 1.0]", "B = [0, 0]", "axes.paper.B", "all zeros"),
    ("B = [1.0, 1.0]", "B = [1.0, 1.0e300]", "axes.paper.B", "magnitude"),
    ('kind = "intermittent"', 'kind = "intermittent"\nlost_frames = 1000000', "policy.lost_frames", "lost frames"),
    ('kind = "intermittent"', 'kind = "intermittent"\narrival_tolerance = 1e6', "policy.arrival_tolerance",
     "arrival ball"),
    ('kind = "intermittent"', 'kind = "intermittent"\nlost_frames = true', "policy.lost_frames", "whole number"),
    ("sample_rate = 10000 ", "sample_rate = 10000\nbitrat = 5e5 ", "channel.bitrat", "did you mean 'bitrate'?"),
    ("sample_rate = 10000 ", "sample_rate = 1e-300 ", "channel.sample_rate", "steps"),
    ("sample_rate = 10000 ", 'sample_rate = "fast" ', "channel.sample_rate", "must be a number"),
    ("sample_rate = 10000 ", "sample_rate = 3000 ", "channel.sample_rate", "nearest valid rates"),
    ("[axes.paper]", "[axes.paper]\nalhpa = 1", "axes.paper.alhpa", "did you mean 'alpha'?"),
    ('kind = "intermittent"', 'kind = "intermittent"\nlost_frame = 1', "policy.lost_frame",
     "did you mean 'lost_frames'?"),
    ("dt = 0.0001", "dt = 1e-320", "dt", ">= 1e-09"),
    ("dt = 0.0001", 'dt = "0.0001"', "dt", "must be a number"),
    ("duration = 0.6615", "duration = 1e300", "duration", "steps"),
    ("duration = 0.6615", "duration = nan", "duration", "finite"),
    ("duration = 0.6615", "duration = true", "duration", "must be a number"),
    ("seed = 1", "seed = -1", "seed", ">= 0"),
    ("seed = 1", 'seed = "1"', "seed", "whole number"),
    ('name = "paper-example"', "name = [1]", "name", "must be a string"),
    ("drones = 1", "drones = 1.0", "fleet.drones", "whole number"),
    ("drones = 1", "drones = -3", "fleet.drones", ">= 1"),
    ('axes = ["paper"]', 'axes = "paper"', "fleet.axes", "non-empty list"),
    ('axes = ["paper"]', "axes = []", "fleet.axes", "non-empty list"),
    ("paper = [-0.14, 0.01]", 'paper = "far"', "fleet.initial_state.paper", "got 'far'"),
    ("paper = [-0.14, 0.01]", "paper = {x = 1}", "fleet.initial_state.paper", "numbers"),
    ("paper = [-0.14, 0.01]", "paper = [nan, 0.0]", "fleet.initial_state.paper", "non-finite"),
    ('model = "worst-case"', "model = 5", "wind.model", "wind model"),
    ("[axes.paper]", "[axes.paper]\n[axes.paper]", "axes", "not valid TOML"),
    ('kind = "intermittent"', 'kind = ["intermittent"]', "policy.kind", "must be one of"),
    ("duration = 0.6615", "duration = 1" + "0" * 30, "duration", "64-bit"),
    ("seed = 1", "seed = -1" + "0" * 30, "seed", "64-bit"),
    ("paper = [-0.14, 0.01]", "paper = [1" + "0" * 400 + ", 0]", "fleet.initial_state.paper", "64-bit"),
    ("drones = 1", "drones = 9223372036854775807", "fleet.drones", "at most"),
    ('kind = "intermittent"', 'kind = "periodic"\non_time = 1e-300\noff_time = 0.1', "policy.on_time",
     "at least one step"),
]


@pytest.mark.parametrize("old, new, key, fragment", HOSTILE, ids=[h[1][:40] for h in HOSTILE])
def test_hostile_value_is_named(tmp_path, capsys, old, new, key, fragment):
    path = write(tmp_path, "hostile.toml", changed(PAPER, old, new))
    line = refused(capsys, ["design", path])
    assert fragment in line
    if fragment != "not valid TOML":
        assert f"{path}: {key}: " in line


def test_stiff_but_controllable_axis_is_accepted():
    """The controllability test does not depend on units: A = [[0, 1], [0, -1e6]] is controllable,
    and so is any diagonal change of state units of a controllable model."""
    model = AxisModel.build([[0.0, 1.0], [0.0, -1e6]], [0.0, 1.0], 1.0, 0.2, alpha=0.1)
    assert model.lam.tolist() == [-1e6, 0.0]
    rng = np.random.default_rng(5)
    A, B = np.array([[0.0, 1.0], [0.0, -0.4]]), np.array([0.0, 1.0])
    for _ in range(20):
        T = np.diag(10.0 ** rng.uniform(-8, 8, 2))
        AxisModel.build(T @ A @ np.linalg.inv(T), T @ B * 10.0 ** rng.uniform(-8, 8), 1.0, 0.2, alpha=0.1)


@pytest.mark.parametrize("A, B", [([[2.0, 0.0], [0.0, 2.0]], [1.0, 1.0]),
                                  ([[1.0, 0.0], [0.0, 10.0]], [1.0, 0.0]),
                                  ([[0.0, 1.0], [0.0, -1e6]], [1.0, 0.0])])
def test_uncontrollable_stays_uncontrollable_in_any_units(A, B):
    for scale in (1e-6, 1.0, 1e6):
        T = np.diag([1.0, scale])
        with pytest.raises(ModelError, match="not controllable") as err:
            AxisModel.build(T @ np.asarray(A) @ np.linalg.inv(T), T @ np.asarray(B), 1.0, 0.2, alpha=0.1)
        assert err.value.key == "A"


# ----------------------------------------------------------------------------
# Sizes that cannot be allocated: refused before anything runs, with the memory they need
# ----------------------------------------------------------------------------
BIG_FLEET = changed(FLEET, "drones = 10", "drones = 1000000000")
LONG_RUN = changed(FLEET, "duration = 60.0", "duration = 1e12")


@pytest.mark.parametrize("text, key", [(BIG_FLEET, "fleet.drones"), (LONG_RUN, "duration")])
def test_run_too_big_for_memory(tmp_path, capsys, text, key):
    path = write(tmp_path, "big.toml", text)
    line = refused(capsys, ["run", path, "--out", tmp_path / "out", "--quiet"])
    assert f"{path}: {key}: " in line and "of memory" in line and "available" in line
    assert not (tmp_path / "out").exists()


def test_compare_too_big_for_memory(tmp_path, capsys):
    path = write(tmp_path, "big.toml", BIG_FLEET)
    line = refused(capsys, ["compare", path, "--out", tmp_path / "out"])
    assert f"{path}: fleet.drones: " in line and "of memory" in line


@pytest.mark.parametrize("grid, key", [('"fleet.drones" = [2, 1000000000]', "grid.fleet.drones"),
                                       ('"duration" = [1.0, 1e12]', "grid.duration")])
def test_sweep_grid_point_too_big_for_memory(tmp_path, capsys, grid, key):
    write(tmp_path, "base.toml", FLEET)
    sweep = write(tmp_path, "sweep.toml", f'base = "base.toml"\n[grid]\n{grid}\n')
    line = refused(capsys, ["sweep", sweep, "--out", tmp_path / "out", "--quiet"])
    assert f"{sweep}: {key}: " in line and "of memory" in line
    assert not (tmp_path / "out" / "runs").exists()


@pytest.mark.parametrize("flags, key", [(["--drones", "5,1000000000"], "--drones"),
                                        (["--drones", "5", "--duration", "1e12"], "--duration")])
def test_size_flags_too_big_for_memory(tmp_path, capsys, flags, key):
    scenario = ROOT / "scenarios" / "fleet-30-shared.toml"
    line = refused(capsys, ["size", scenario, *flags, "--out", tmp_path / "out", "--quiet"])
    assert f"error: {key}: " in line and "of memory" in line
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------
# Sweep files
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("body, key, fragment", [
    ('replicates = 1000000000000\n', "replicates", "more than a sweep may hold"),
    ('[grid]\n"seed" = [' + ", ".join(map(str, range(400))) + ']\n"fleet.drones" = ['
     + ", ".join(map(str, range(1, 400))) + "]\n", "grid", "more than a sweep may hold"),
    ('replicates = 3\n[grid]\n"seed" = [' + ", ".join(map(str, range(400))) + ']\n"fleet.drones" = ['
     + ", ".join(map(str, range(1, 400))) + "]\n", "grid", "more than a sweep may hold"),
    ('[grid]\n"axes.north.A.0" = [1]\n', "grid.axes.north.A.0", "not a table"),
    ('[grid]\n"fleet" = [1]\n', "grid.fleet", "must be a table"),
    ('[grid]\n"seed" = [-1]\n', "grid.seed", ">= 0"),
    ('[grid]\n"fleet.drone" = [1]\n', "grid.fleet.drone", "did you mean 'drones'?"),
    ('replicates = "2"\n', "replicates", "whole number"),
    ('[grid]\n"duration" = 5\n', "grid.duration", "non-empty list"),
], ids=lambda v: v[:30] if isinstance(v, str) else None)
def test_hostile_sweep_file(tmp_path, capsys, body, key, fragment):
    write(tmp_path, "base.toml", FLEET)
    sweep = write(tmp_path, "sweep.toml", f'base = "base.toml"\n{body}')
    line = refused(capsys, ["sweep", sweep, "--out", tmp_path / "out", "--quiet"])
    assert f"{sweep}: {key}: " in line and fragment in line


@pytest.mark.parametrize("base, fragment", [('"missing.toml"', "no scenario file"), ("3", "must be a string"),
                                            ('"."', "no scenario file")])
def test_sweep_base_that_is_no_scenario(tmp_path, capsys, base, fragment):
    sweep = write(tmp_path, "sweep.toml", f"base = {base}\n")
    line = refused(capsys, ["sweep", sweep, "--out", tmp_path / "out", "--quiet"])
    assert f"{sweep}: base: " in line and fragment in line


# ----------------------------------------------------------------------------
# Flags
# ----------------------------------------------------------------------------
SHARED = ROOT / "scenarios" / "fleet-30-shared.toml"


@pytest.mark.parametrize("argv, flag", [
    (["run", ROOT / "scenarios" / "paper-example.toml", "--seed", "-1"], "--seed"),
    (["run", ROOT / "scenarios" / "paper-example.toml", "--seed", "x"], "--seed"),
    (["compare", ROOT / "scenarios" / "paper-example.toml", "--seed", "-5"], "--seed"),
    (["sweep", ROOT / "scenarios" / "sweep-example.toml", "--out", "o", "--workers", "0"], "--workers"),
    (["sweep", ROOT / "scenarios" / "sweep-example.toml", "--out", "o", "--workers", "-2"], "--workers"),
    (["size", SHARED, "--drones", "5", "--workers", "two"], "--workers"),
    (["size", SHARED, "--drones", "1e9"], "--drones"),
    (["size", SHARED, "--drones", ""], "--drones"),
    (["size", SHARED, "--drones", "5", "--tolerance", "nan"], "--tolerance"),
    (["size", SHARED, "--drones", "5", "--tolerance", "inf"], "--tolerance"),
    (["size", SHARED, "--drones", "5", "--duration", "-1"], "--duration"),
    (["size", SHARED, "--drones", "5", "--duration", "1e400"], "--duration"),
    (["size", SHARED, "--drones", "5", "--seeds", "1000000000000"], "--seeds"),
    (["size", SHARED, "--drones", ",".join(map(str, range(1, 5000)))], "--drones"),
    (["run"], "scenario"),
    (["fly", "x.toml"], "invalid choice"),
])
def test_hostile_flag_is_named(tmp_path, capsys, monkeypatch, argv, flag):
    monkeypatch.chdir(tmp_path)
    line = refused(capsys, argv)
    assert flag in line
    assert not (tmp_path / "o").exists()


def test_installed_command_one_line_for_a_binary_file(tmp_path):
    """The real command line, as a user runs it: exit status 2 and one line, no traceback."""
    path = write(tmp_path, "image.toml", b"\x89PNG\r\n\x1a\n\x00\x00")
    proc = subprocess.run([sys.executable, "-m", "fleet_sim", "run", str(path)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert f"{path}: is a binary file" in proc.stderr


# ----------------------------------------------------------------------------
# Outputs: checked before anything runs, names never paths
# ----------------------------------------------------------------------------
PAPER_FILE = ROOT / "scenarios" / "paper-example.toml"


@pytest.mark.parametrize("argv, flag", [
    (["run", PAPER_FILE, "--tlog", "{tmp}/missing/run.tlog"], "--tlog"),
    (["run", PAPER_FILE, "--tlog", "{tmp}"], "--tlog"),
    (["run", PAPER_FILE, "--out", "{tmp}/file.txt"], "--out"),
    (["run", PAPER_FILE, "--out", "{tmp}/file.txt/below"], "--out"),
    (["compare", ROOT / "scenarios" / "fleet-10.toml", "--out", "{tmp}/file.txt/below"], "--out"),
    (["sweep", ROOT / "scenarios" / "sweep-example.toml", "--out", "{tmp}/file.txt/below"], "--out"),
    (["size", SHARED, "--drones", "5", "--out", "{tmp}/file.txt/below"], "--out"),
    (["design", PAPER_FILE, "--plot", "{tmp}/missing/design.png"], "--plot"),
    (["run", PAPER_FILE, "--out", ""], "--out"),
    (["run", PAPER_FILE, "--tlog", ""], "--tlog"),
])
def test_unwritable_output_is_refused_before_the_run(tmp_path, capsys, monkeypatch, argv, flag):
    (tmp_path / "file.txt").write_text("a file, not a folder")

    def never(*args, **kwargs):
        raise AssertionError("simulated before the outputs were checked")

    monkeypatch.setattr("fleet_sim.runner.simulate", never)
    line = refused(capsys, [str(a).replace("{tmp}", str(tmp_path)) for a in argv])
    assert f"error: {flag}: " in line


def test_scenario_name_never_becomes_a_path(tmp_path, capsys, monkeypatch):
    """``name = "../../x"`` or an absolute path: the default folder is a slug under out/."""
    monkeypatch.chdir(tmp_path)
    for name, folder in (("../../escaped", "escaped"), ("/tmp/absolute", "tmp-absolute"), ("..", "scenario")):
        path = write(tmp_path, "named.toml", changed(PAPER, 'name = "paper-example"', f"name = {name!r}"))
        assert main(["run", str(path), "--quiet"]) == 0
        assert (tmp_path / "out" / folder / "summary.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["named.toml", "out"]
    assert not Path("/tmp/absolute").exists()


def test_cluster_without_dask(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask", None)
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    write(tmp_path, "base.toml", changed(FLEET, "duration = 60.0", "duration = 0.2"))
    sweep = write(tmp_path, "sweep.toml", 'base = "base.toml"\n')
    line = refused(capsys, ["sweep", sweep, "--out", tmp_path / "out", "--cluster", "tcp://127.0.0.1:8786"])
    assert "--cluster: needs Dask" in line


def test_cluster_that_cannot_be_reached(tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    write(tmp_path, "base.toml", changed(FLEET, "duration = 60.0", "duration = 0.2"))
    sweep = write(tmp_path, "sweep.toml", 'base = "base.toml"\n')
    line = refused(capsys, ["sweep", sweep, "--out", tmp_path / "out", "--cluster", "tcp://127.0.0.1:9"])
    assert "--cluster: cannot reach a Dask scheduler" in line


def test_init_into_a_path_below_a_file(tmp_path, capsys):
    (tmp_path / "file.txt").write_text("a file, not a folder")
    line = refused(capsys, ["init", "fleet-10", tmp_path / "file.txt" / "x.toml"])
    assert "error: FILE: cannot write" in line


def test_a_W_too_small_for_the_design_to_resolve(tmp_path, capsys):
    """A 3-state axis whose W is tiny against its dynamics (S* thinner than the design resolves,
    policies.sets.THINNEST): exit status 2 naming the file and W's key, with the width ratio."""
    lag = (ROOT / "scenarios" / "quadrotor-actuator-lag.toml").read_text()
    path = write(tmp_path, "needle.toml", changed(lag, "scales = [1.5, 2.0, 100.0]         # W:",
                                                   "scales = [1e-6, 1e-5, 1e-3]         # W:"))
    line = refused(capsys, ["design", path])
    assert f"{path}: axes.north.scales: " in line and "thinner than the design resolves" in line
