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
    result = runner.invoke(app, ["bench", "--routes", "5", "--first-route", "5"])
    assert result.exit_code != 0 and "first_route" in result.output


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


def test_suites_are_prefix_stable():
    """Route i of a seed is the same for every suite size above i (a Leaderboard route file)."""
    short, long = (
        Suite("hills", routes=3, seed=7).specs(),
        Suite("hills", routes=120, seed=7).specs(),
    )
    assert short == long[:3]
    assert len({s.town_seed for s in long[:100]}) == 100  # a round visits every test town once
    assert Suite("graded", routes=3, seed=7).specs()[0].town_seed == short[0].town_seed
    later = Suite("hills", routes=120, seed=7, first=100).specs()  # a run of the later routes
    assert later == long[100:] and later[0].index == 100
    with pytest.raises(ValueError, match="first"):
        Suite("hills", routes=3, first=3).specs()


def test_hard_suite_world_and_events_switch():
    hard = Suite("hard", routes=2).specs()[0]
    assert (hard.relief, hard.lanes_per_direction, hard.route_length) == ("hills", 1, 600.0)
    assert hard.event_spacing > 0 and hard.traffic_density > 4.0
    graded = Suite("graded", routes=1).specs()[0]
    assert graded.event_spacing == 0.0 and graded.route_length == 300.0
    assert Suite("graded", routes=1, events=True).specs()[0].event_spacing == hard.event_spacing
    assert Suite("hard", routes=1, route_length=200.0).specs()[0].route_length == 200.0


def test_bench_json_carries_success_events_efficiency_and_comfort(tmp_path):
    from nmr_agent.evaluation.bench import run_suite

    out = run_suite(Suite("hard", routes=1, route_length=250.0), "expert", workers=1,
                    progress=False)  # fmt: skip
    r = out["routes"][0]
    assert r["events"] and {"kind", "state"} <= set(r["events"][0])
    assert r["efficiency"] == 1.0 and r["mean_speed"] > 2.0  # the expert is its own reference
    assert 0.0 <= r["comfort"]["uncomfortable"] <= 1.0
    s = out["summary"]
    for key in ("success_rate", "event_success", "efficiency", "uncomfortable_fraction"):
        assert key in s


@pytest.mark.slow
def test_ray_backend_gives_the_process_backend_results():
    pytest.importorskip("ray")
    from nmr_agent.evaluation.bench import run_suite

    suite = Suite("hard", routes=2, route_length=120.0)
    local = run_suite(suite, "expert", workers=2, progress=False, max_steps=150)
    remote = run_suite(suite, "expert", workers=2, progress=False, max_steps=150, backend="ray")
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in local["routes"]]
    assert strip == [{k: v for k, v in r.items() if k != "wall_s"} for r in remote["routes"]]
    assert remote["backend"] == "ray"


def test_bench_cli_switches_events_on_and_names_a_bad_backend(tmp_path):
    bad = runner.invoke(app, ["bench", "--backend", "slurm"])
    assert bad.exit_code != 0 and "backend" in bad.output
    out = tmp_path / "events.json"
    args = ["bench", "--events", "--routes", "1", "--route-length", "150", "--workers", "1"]
    result = runner.invoke(app, [*args, "--max-grade", "0.05", "--json", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert data["suite"]["events"] and data["routes"][0]["event_spacing"] > 0
    assert "success" in result.output and "efficiency" in result.output
