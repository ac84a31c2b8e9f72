"""``fleet-sim compare``: every policy on the same scenario."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from fleet_sim.cli import main
from fleet_sim.compare import policy_overrides
from fleet_sim.scenario import POLICIES, load_scenario

ROOT = Path(__file__).resolve().parents[1]


def test_compare_writes_one_row_per_policy(tmp_path):
    """compare.csv has every policy with the summary figures; continuous keeps the link on."""
    scenario = tmp_path / "short.toml"
    scenario.write_text((ROOT / "scenarios" / "fleet-10.toml").read_text()
                        .replace("duration = 60.0", "duration = 2.0").replace("drones = 10", "drones = 4"))
    out = tmp_path / "cmp"
    assert main(["compare", str(scenario), "--out", str(out)]) == 0
    table = pd.read_csv(out / "compare.csv").set_index("policy")
    assert list(table.index) == list(POLICIES)
    assert table.loc["continuous", "link_duty"] == 1.0
    assert table.loc["intermittent", "comm_time_s"] < table.loc["continuous", "comm_time_s"]
    assert table.loc["intermittent", "safety_violations"] == 0
    assert (out / "compare.png").stat().st_size > 10_000
    assert "link policies compared" in (out / "compare.md").read_text()


def test_periodic_baseline_comes_from_the_design():
    """Without its own on/off times the periodic baseline uses t_max and t_off of the design."""
    path = ROOT / "scenarios" / "fleet-10.toml"
    base = load_scenario(path)
    table = policy_overrides(base, "periodic")["policy"]
    designs = [a.design for a in base.axes.values()]
    assert table["on_time"] == max(d.t_max_used for d in designs)
    assert table["off_time"] == min(d.t_off for d in designs)
