"""scripts/failure_causes.py: the failure classes and the action-2 grasp read from eval records."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("failure_causes", REPO / "scripts" / "failure_causes.py")
fc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fc)  # type: ignore[union-attr]


def _record(held="trefoil", before="trefoil", after="trefoil", found="none", events=None) -> dict:
    inv = {k: {"knot": v} for k, v in (("held", held), ("before_tug", before), ("after_tug", after))}
    return {"seed": 1, "success": False, "judge": {"knot_found": found, "invariants": inv}, "events": events}


def _grasp(step: int, name: str, side: str) -> dict:
    return {"step": step, "kind": "grasp", "name": name, "detail": {"side": side, "link": 70}}


PHASES = [{"step": 0, "kind": "phase", "name": "initial", "detail": {}}] + [
    {"step": 10, "kind": "phase", "name": "action2", "detail": {}}
]


def test_the_failure_classes_follow_the_judges_readings():
    assert fc.cause(_record(held="unknot")) == "never held"
    assert fc.cause(_record(before="unknot")) == "lost freed"
    assert fc.cause(_record(after="unknot")) == "lost in the tug"
    assert fc.cause(_record(found="end-artifact")) == "end artifact"


def test_the_action_2_grasp_is_read_from_the_right_hands_events():
    let_go = _grasp(11, "released", "right")
    assert fc.action2_grasp(_record(events=[*PHASES, let_go, _grasp(20, "made", "right")])) == "made"
    assert fc.action2_grasp(_record(events=[*PHASES, let_go])) == "missed"
    # a grasp by the left, or one made before action 2, is not the right's action-2 grasp
    assert fc.action2_grasp(_record(events=[*PHASES, let_go, _grasp(20, "made", "left")])) == "missed"
    # the right never let go (the shipped overhand) or no events recorded: nothing to count
    assert fc.action2_grasp(_record(events=[*PHASES, _grasp(3, "made", "right")])) is None
    assert fc.action2_grasp(_record(events=None)) is None


def _bow_record(held: int, before: int, after: int, right_links: list[int]) -> dict:
    inv = {
        k: {"knot": "unknot", "bights": [[10 * i, 10 * i + 5] for i in range(n)]}
        for k, n in (("held", held), ("before_tug", before), ("after_tug", after))
    }
    events = [*PHASES] + [
        {"step": 20 + i, "kind": "grasp", "name": "made", "detail": {"side": "right", "link": link}}
        for i, link in enumerate(right_links)
    ]
    return {
        "seed": 1,
        "success": False,
        "spec": {"knot": "bowknot"},
        "judge": {"knot_found": "slip", "invariants": inv},
        "events": events,
    }


def test_a_bow_fails_by_its_bights_and_its_grasp_counts_as_the_left_tails():
    # a bow needs two bights at each of the judge's readings; the right holds nothing before
    # action 2, so no grasp made in it is a miss, and one on a link past the left tail is the
    # wrong strand
    assert fc.cause(_bow_record(1, 1, 1, [24])) == "never held"
    assert fc.cause(_bow_record(2, 1, 1, [24])) == "lost freed"
    assert fc.cause(_bow_record(2, 2, 0, [24])) == "lost in the tug"
    assert fc.action2_grasp(_bow_record(1, 1, 1, [24])) == "made"
    assert fc.action2_grasp(_bow_record(1, 1, 1, [])) == "missed"
    assert fc.wrong_strand(_bow_record(1, 1, 1, [95, 24])) is True
    assert fc.wrong_strand(_bow_record(1, 1, 1, [24])) is False
    assert fc.wrong_strand(_record(events=PHASES)) is None  # an overhand: not counted


def test_a_missed_grasp_counts_as_recovered_only_if_the_right_grasps_after_it():
    miss = _grasp(20, "missed", "right")
    assert fc.recovery(_record(events=[*PHASES, miss, _grasp(30, "made", "right")])) == "recovered"
    assert fc.recovery(_record(events=[*PHASES, _grasp(15, "made", "right"), miss])) == "unrecovered"
    assert fc.recovery(_record(events=[*PHASES, miss, _grasp(30, "made", "left")])) == "unrecovered"
    # the left's miss, no miss at all, no events: nothing to count
    assert fc.recovery(_record(events=[*PHASES, _grasp(20, "missed", "left")])) is None
    assert fc.recovery(_record(events=[*PHASES, _grasp(30, "made", "right")])) is None
    assert fc.recovery(_record(events=None)) is None


def test_the_script_prints_a_row_per_file_and_refuses_a_bad_file(tmp_path):
    good = tmp_path / "cell.json"
    good.write_text(json.dumps([_record(held="unknot", events=[*PHASES, _grasp(11, "released", "right")])]))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    out = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "failure_causes.py"), str(good)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert "| cell.json | 0/1 | 1 | 0 | 0 | 0 | 0 | 0 | 1 | - | 0/0 |" in out.stdout
    out = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "failure_causes.py"), str(bad)],
        capture_output=True,
        text=True,
    )
    assert out.returncode != 0 and "bad.json" in out.stderr
