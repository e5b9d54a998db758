import json

import pytest
from typer.testing import CliRunner

from nmr_agent.cli import app
from nmr_agent.evaluation.bench import Suite

runner = CliRunner()


def test_bench_two_short_routes_writes_the_json(tmp_path):
    out = tmp_path / "bench.json"
    result = runner.invoke(
        app,
        ["bench", "--routes", "2", "--route-length", "40", "--workers", "1", "--json", str(out)],
    )
    assert result.exit_code == 0, result.output
    assert "DS" in result.output
    data = json.loads(out.read_text())
    assert data["agent"] == "expert"
    from nmr_env.records import ROUNDING_FIELDS, machine, same_rounding

    assert set(ROUNDING_FIELDS) <= set(data["machine"]) and same_rounding(
        data["machine"], machine()
    )
    assert not same_rounding(data["machine"], {**data["machine"], "cpu_model": "another"})
    assert data["suite"]["name"] == "graded" and data["suite"]["max_grade"] == 0.12
    assert len(data["routes"]) == 2
    for r in data["routes"]:
        for key in (
            "town_seed",
            "seed",
            "length",
            "route_completion",
            "infraction_penalty",
            "driving_score",
            "infractions",
            "end_reason",
        ):
            assert key in r
    summary = data["summary"]
    for key in ("driving_score", "route_completion", "infraction_score", "infractions_per_km"):
        assert key in summary
    expected = sum(r["driving_score"] for r in data["routes"]) / 2
    assert summary["driving_score"] == pytest.approx(expected)


def test_suites_pair_graded_and_flat_on_test_towns():
    graded, flat = Suite("graded", routes=5).specs(), Suite("flat", routes=5).specs()
    assert [(s.town_seed, s.seed) for s in graded] == [(s.town_seed, s.seed) for s in flat]
    assert all(900 <= s.town_seed < 1000 for s in graded)
    assert not graded[0].flat and flat[0].flat
    assert Suite("graded", routes=5, seed=1).specs() != graded


def test_bench_rejects_bad_arguments():
    assert runner.invoke(app, ["bench", "--suite", "moon"]).exit_code != 0
    result = runner.invoke(app, ["bench", "--agent", "pilot"])
    assert result.exit_code != 0 and "agent" in result.output


def test_bench_agent_settings_are_checked():
    for args, named in (
        (["--agent-set", "light_on=0.6"], "learned agents"),  # the expert has no such rule
        (["--agent", "nmr", "--agent-set", "light_of=0.6"], "light_of"),
        (["--agent", "nmr", "--agent-set", "light_on"], "NAME=VALUE"),
        (["--agent", "nmr", "--agent-set", "light_on=high"], "light_on"),
        (["--agent", "nmr", "--agent-set", "speed_segments=2.5"], "speed_segments"),
    ):
        result = runner.invoke(app, ["bench", "--routes", "1", *args])
        assert result.exit_code != 0 and named in result.output, result.output
