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
    assert "| cell.json | 0/1 | 1 | 0 | 0 | 0 | 0 | 0 | 1 |" in out.stdout
    out = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "failure_causes.py"), str(bad)],
        capture_output=True,
        text=True,
    )
    assert out.returncode != 0 and "bad.json" in out.stderr
