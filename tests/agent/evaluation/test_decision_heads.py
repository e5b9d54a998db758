import pytest

from nmr_agent.evaluation.decision_heads import decision_metrics
from nmr_env.labels import BRAKE_CAUSES

NONE, RED, WALKER, CAR = (
    BRAKE_CAUSES.index(c) for c in ("none", "red_light", "pedestrian", "vehicle")
)


def _frame(cause, cause_true):
    """A frame with no light (state 0, distances 0) and the given brake causes."""
    return (0, 0, 0.0, 0.0, cause, cause_true)


def test_each_brake_cause_has_its_recall_and_a_cause_never_labelled_has_none():
    # 4 walker frames, one read as a walker, one as a red, two as no brake; 2 reds, both right
    walkers = [_frame(WALKER, WALKER), _frame(RED, WALKER), _frame(NONE, WALKER)]
    frames = [*walkers, _frame(NONE, WALKER), _frame(RED, RED), _frame(RED, RED)]
    frames.append(_frame(NONE, NONE))
    m = decision_metrics(frames, [0] * len(frames), ["all"])
    assert m["brake_recall_pedestrian"] == pytest.approx(0.25)
    assert m["brake_recall_red_light"] == pytest.approx(1.0)
    assert m["brake_recall_vehicle"] is None  # no vehicle frame
    # any brake against none: 4 of 6 braking frames flagged, 4 of 4 flags right
    assert m["brake_recall"] == pytest.approx(4 / 6) and m["brake_precision"] == pytest.approx(1.0)
    assert m["brake_cause_accuracy"] == pytest.approx(4 / 7)
