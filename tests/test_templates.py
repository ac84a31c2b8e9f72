"""``fleet-sim init``: the example scenarios as templates, written where asked, that run as written."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from fleet_sim.cli import main
from fleet_sim.runner import simulate
from fleet_sim.scenario import load_scenario
from fleet_sim.sweep import load_sweep
from fleet_sim.templates import DEFAULT_TEMPLATE, list_templates, template, template_text, write_template

ROOT = Path(__file__).resolve().parents[1]
TEMPLATES = {t.name: t for t in list_templates()}


def test_every_example_scenario_is_a_template():
    assert sorted(TEMPLATES) == sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))
    for name, t in TEMPLATES.items():
        assert template_text(name) == (ROOT / "scenarios" / f"{name}.toml").read_text()
        assert t.description and t.description[0].isupper() and t.description.endswith(".")
        assert "\n" not in t.description and not t.description.startswith("#")
    assert TEMPLATES["sweep-example"].kind == "sweep" and TEMPLATES["sweep-example"].base == "fleet-10.toml"
    assert TEMPLATES["fleet-10"].kind == "scenario" and TEMPLATES["fleet-10"].base is None
    assert TEMPLATES["fleet-10"].description.startswith("A fleet of 10 quadrotors")
    assert template("paper-example.toml").name == "paper-example"


def test_init_list_prints_one_line_per_template(capsys):
    assert main(["init", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == sorted(TEMPLATES)
    assert any(ln.startswith("sweep-schedulers") and "[sweep of fleet-30-shared.toml" in ln for ln in lines)


def short_copy(path: Path, steps: int = 25) -> Path:
    """``path`` with its duration cut to ``steps`` simulation steps (nothing else changed)."""
    dt = load_scenario(path).dt
    text, count = re.subn(r"(?m)^duration = [0-9.eE+-]+", f"duration = {steps * dt!r}", path.read_text())
    assert count == 1
    short = path.with_name(f"{path.stem}-short.toml")
    short.write_text(text)
    return short


@pytest.mark.parametrize("name", sorted(n for n, t in TEMPLATES.items() if t.kind == "scenario"))
def test_each_scenario_template_runs_as_written(name, tmp_path, capsys):
    target = tmp_path / "mine" / f"my-{name}.toml"  # another name, in a new folder
    assert main(["init", name, str(target)]) == 0
    assert f"fleet-sim run {target}" in capsys.readouterr().out
    assert target.read_text() == template_text(name)
    scenario = load_scenario(target)  # valid as written
    assert scenario.fleet.drones >= 1
    out = tmp_path / "out"
    assert main(["run", str(short_copy(target)), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["drones"] == scenario.fleet.drones and summary["duration_s"] > 0


@pytest.mark.parametrize("name", sorted(n for n, t in TEMPLATES.items() if t.kind == "sweep"))
def test_each_sweep_template_runs_where_written(name, tmp_path):
    target = tmp_path / "study" / "my-sweep.toml"
    written = write_template(name, target)
    base = TEMPLATES[name].base
    assert written == [target, target.parent / base]
    assert (target.parent / base).read_text() == template_text(base)
    sweep = load_sweep(target)  # base found next to it; every grid point valid
    assert sweep.base == (target.parent / base).resolve() and len(sweep.runs) >= 2
    run = sweep.runs[-1]
    scenario = load_scenario(sweep.base, {**run.overrides, "duration": 25 * load_scenario(sweep.base).dt})
    result = simulate(scenario, seed=run.seed)
    assert result.totals["duration"] > 0
    # a second sweep next to the first keeps the base scenario that is already there
    assert write_template(name, target.parent / "again.toml") == [target.parent / "again.toml"]


def test_init_defaults_refusals_and_force(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["init"]) == 0
    default = tmp_path / f"{DEFAULT_TEMPLATE}.toml"
    assert default.read_text() == template_text(DEFAULT_TEMPLATE)
    default.write_text("# mine\n")
    assert main(["init"]) == 2  # never overwrites without --force
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"fleet-sim: error: {DEFAULT_TEMPLATE}.toml: exists; add --force to overwrite it"]
    assert default.read_text() == "# mine\n"
    assert main(["init", "--force"]) == 0 and default.read_text() == template_text(DEFAULT_TEMPLATE)
    (tmp_path / "folder").mkdir()
    assert main(["init", "paper-example", "folder"]) == 0  # a folder: NAME.toml inside
    assert (tmp_path / "folder" / "paper-example.toml").is_file()
    capsys.readouterr()
    assert main(["init", "fleet-30-shard"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown template 'fleet-30-shard'" in err[0] and "did you mean 'fleet-30-shared'" in err[0]
    assert main(["init", "nothing-like-it"]) == 2
    assert "did you mean" not in capsys.readouterr().err
    # a sweep written over its own base scenario is refused
    assert main(["init", "sweep-example", "fleet-10.toml", "--force"]) == 2
    assert "its own base scenario" in capsys.readouterr().err
