import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from nmr_agent.cli import app
from nmr_agent.evaluation.bench import Suite
from nmr_agent.evaluation.trace import TraceRow, trace_route

runner = CliRunner()


def test_the_expert_starts_on_its_route_and_the_trace_says_so():
    spec = Suite("graded", routes=2).specs()[1]
    rows, score = trace_route(spec, "expert", every=5, max_steps=40)
    assert [round(r.time, 1) for r in rows] == [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]
    assert score["end_reason"] == "step_limit"
    # the route starts at the ego, along its heading: the expert holds it within centimetres
    assert all(abs(r.lateral) < 0.3 and abs(r.heading_error) < 5.0 for r in rows)
    assert rows[-1].progress > rows[0].progress > 0
    assert all(math.isnan(r.aim) and r.waypoints == [] for r in rows)  # no plan to show
    assert all(math.isnan(r.path_bearing) for r in rows)
    # the route's lane centre 10 m ahead of a car on it, along it: ahead, not behind
    assert all(abs(r.route_bearing) < 60.0 for r in rows)
    # the true light governing the lane: none within 60 m, or a state and its line's distance
    for r in rows:
        assert (r.light == "" and math.isnan(r.light_distance)) or (
            r.light in ("red", "yellow", "green") and -5.0 < r.light_distance <= 60.0
        )
    # the expert's target is the observation's: ahead, tens of metres away
    assert 0 < rows[0].target[0] < 45


def test_trace_cli_prints_the_rows_and_the_score_and_checks_its_arguments(tmp_path):
    args = ["trace", "--agent", "expert", "--route", "1", "--routes", "2", "--max-steps", "20"]
    result = runner.invoke(app, [*args, "--every", "10", "--json", str(tmp_path / "t.json")])
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert lines[0].split()[:2] == ["t", "s"] and len(lines) == 4
    assert lines[-1].startswith("route 1 of graded") and "end step_limit" in lines[-1]
    written = json.loads((tmp_path / "t.json").read_text())
    assert [r["time"] for r in written["rows"]] == pytest.approx([1.0, 2.0])
    assert written["score"]["end_reason"] == "step_limit"
    bad = runner.invoke(app, ["trace", "--route", "3", "--routes", "2"])
    assert bad.exit_code != 0 and "--route" in bad.output


def test_trace_row_line_is_one_fixed_width_line():
    row = TraceRow(1.0, 2.0, -0.5, 3.0, 4.0, (0.1, 0.5, 0.0), "obstacle", 7.25, "red", 12.5,
                   2.5, (20.0, -1.0), 0.75, 0.6, "pedestrian", 9.5, True, -12.5, -40.0,
                   waypoints=[(1.0, 0.0), (2.0, 0.1)])  # fmt: skip
    text = row.line()
    assert "\n" not in text and "obstacle" in text and "( 2.0,+0.1)" in text
    fields = text.split()
    assert np.isclose(float(fields[2]), -0.5)
    # the hazard's distance as the agent reads it, then the true light and its stop line
    assert fields[9:13] == ["obstacle", "7.2", "red", "12.5"]
    # the agent's brake p and actor p, then the actor the expert would stop for and its distance
    assert fields[16:21] == ["0.75", "0.60", "pede", "9.5", "seen"]
    # the predicted path's bearing at its end, then the route's as far ahead
    assert fields[21:23] == ["-12.5", "-40.0"]
