"""`nmr compare`: two bench runs of one suite paired by route."""

import json

import pytest
from typer.testing import CliRunner

from nmr_agent.cli import app
from nmr_agent.evaluation.compare import CompareError, compare_runs, load_run
from nmr_env.records import machine
from nmr_env.scoring import PENALTIES

SUITE = {"name": "hills", "routes": 4, "seed": 0}


def _route(index: int, ds: float, rc: float, causes: tuple[str, ...] = ()) -> dict:
    clean = ds == rc == 100.0
    return {
        "index": index, "driving_score": ds, "route_completion": rc, "length": 300.0,
        "infraction_penalty": ds / rc, "end_reason": "completed" if rc == 100.0 else "blocked",
        "infractions": {**dict.fromkeys(PENALTIES, 0), "red_light": 0 if clean else 1},
        "attribution": [{"event": "red_light", "cause": c, "time": 1.0} for c in causes],
        "efficiency": 0.5, "comfort": {"uncomfortable": 0.1},
    }  # fmt: skip


def _run(agent: str, routes: list[dict], **extra) -> dict:
    return {"agent": agent, "ckpt": None, "suite": SUITE, "routes": routes,
            "machine": machine()} | extra  # fmt: skip


def test_the_difference_is_paired_by_route_over_the_routes_both_drove():
    a = _run("nmr", [_route(0, 100.0, 100.0), _route(1, 70.0, 100.0, ("red_overridden",)),
                     _route(2, 40.0, 80.0, ("red_released",))])  # fmt: skip
    b = _run("nmr", [_route(0, 90.0, 90.0), _route(1, 100.0, 100.0), _route(2, 40.0, 40.0),
                     _route(3, 10.0, 10.0)], suite={**SUITE, "routes": 40})  # fmt: skip
    out = compare_runs(a, b)  # a drove 4 routes of the suite, b 40 of it
    assert out["routes"] == 3  # route 3 only in b: prefix-stable suites pair the common prefix
    d = [10.0, -30.0, 0.0]
    assert out["paired"]["mean"] == pytest.approx(sum(d) / 3)
    mean = sum(d) / 3
    se = (sum((x - mean) ** 2 for x in d) / 2) ** 0.5 / 3**0.5
    assert out["paired"]["se"] == pytest.approx(se)
    assert (out["paired"]["better"], out["paired"]["worse"]) == (1, 1)
    assert out["a"]["driving_score"] == pytest.approx(70.0)
    assert out["b"]["route_completion"] == pytest.approx(230.0 / 3)
    assert {c: k for c, k in out["a"]["causes"].items() if k} == {
        "red_released": 1, "red_overridden": 1}  # fmt: skip
    assert not any(out["b"]["causes"].values()) and out["a"]["success_rate"] == pytest.approx(1 / 3)
    later = _run("nmr", [_route(3, 30.0, 30.0)], suite={**SUITE, "routes": 40, "first": 3})
    out = compare_runs(later, b)  # a run of the later routes (--first-route) pairs with b's
    assert out["routes"] == 1 and out["paired"]["mean"] == pytest.approx(20.0)


def test_runs_that_cannot_be_paired_are_refused():
    a = _run("nmr", [_route(0, 100.0, 100.0)])
    with pytest.raises(CompareError, match="different suites"):
        compare_runs(a, {**a, "suite": {**SUITE, "name": "graded"}})
    with pytest.raises(CompareError, match="different machines"):
        compare_runs(a, {**a, "machine": {**machine(), "isa": "another"}})
    with pytest.raises(CompareError, match="no route"):
        compare_runs(a, {**a, "routes": []})
    with pytest.raises(CompareError, match="no route in common"):
        compare_runs(a, {**a, "routes": [_route(5, 100.0, 100.0)]})


def test_the_command_prints_the_pair_and_names_a_bad_file(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_run("nmr", [_route(0, 100.0, 100.0), _route(1, 50.0, 50.0)])))
    b.write_text(json.dumps(_run("planar", [_route(0, 80.0, 80.0), _route(1, 50.0, 50.0)])))
    out = tmp_path / "cmp.json"
    result = CliRunner().invoke(app, ["compare", str(a), str(b), "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert "a − b: +10.0 ± 10.0 DS" in result.output
    assert json.loads(out.read_text())["paired"]["n"] == 2
    (tmp_path / "bad.json").write_text("{}")
    result = CliRunner().invoke(app, ["compare", str(a), str(tmp_path / "bad.json")])
    assert result.exit_code == 2 and "bad.json: not an `nmr bench --json` file" in result.output
    with pytest.raises(CompareError, match="missing.json: not a readable"):
        load_run(tmp_path / "missing.json")
