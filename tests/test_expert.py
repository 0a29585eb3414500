"""The scripted knotting policies, judged only by the world's judge (docs/motions.md).

Measured (scripts/expert_dev.py): the motion does not tie a knot yet, so the success tests are
strict xfails carrying the measured numbers; they turn into failures (XPASS) the day it does.
"""

from __future__ import annotations

import numpy as np
import pytest

from knotlab import robot as rb
from knotlab.inproc import run_trial
from knotlab.messages import Command, TrialSpec
from knotlab.policy import motions as mo
from knotlab.policy.expert import ExpertPolicy
from knotlab.policy.handcrafted import HandcraftedPolicy
from knotlab.sim.world import World

NOT_YET = (
    "measured: expert 0/1 nominal and 0/1 seed 20000 per knot/pattern (judge: determinant 1); "
    "the left arm cannot reach the right tail at 40 deg pitch without closing in on the right hand, "
    "so the action-1 grasp is never made (docs/motions.md)"
)


class Recorder:
    """A policy wrapper keeping the commands and the joints observed, optionally ending early."""

    def __init__(self, policy, stop_in_phase: str = "", stop_after: int = 0):
        self.policy, self.privileged, self.name = policy, policy.privileged, policy.name
        self.stop_in_phase, self.stop_after = stop_in_phase, stop_after

    @property
    def model_id(self):
        return self.policy.model_id

    def reset(self, spec):
        self.commands, self.joints, self.phase, self.in_phase = [], [], "", 0
        self.policy.reset(spec)

    def observe_state(self, state):
        self.policy.observe_state(state)

    def hidden_state(self):
        return None

    def act(self, obs):
        self.joints.append(obs.joints.copy())
        cmd = self.policy.act(obs)
        self.phase = cmd.phase or self.phase
        self.in_phase = self.in_phase + 1 if self.phase == self.stop_in_phase else 0
        if self.stop_in_phase and self.in_phase > self.stop_after:
            cmd = Command(cmd.trial_id, cmd.step, cmd.targets, done=True)  # action 3 cut short
        self.commands.append(cmd)
        return cmd


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


@pytest.fixture(scope="module")
def overhand_run(world):
    rec = Recorder(ExpertPolicy())
    result = run_trial(world, rec, TrialSpec("exp-oh1", knot="overhand", pattern=1, seed=20000))
    return rec, result


# Slow (40 s a trial on the session-4 rope) and, until a motion knots, three more full trials that
# show what pattern 1 already shows: run them with `pytest -m slow` (issue 11 brings them back).
@pytest.mark.slow
@pytest.mark.parametrize(("knot", "pattern"), [("overhand", 2), ("overhand", 3), ("bowknot", None)])
@pytest.mark.xfail(strict=True, reason=NOT_YET)
def test_expert_ties_the_knot(world, knot, pattern):
    result = run_trial(
        world, ExpertPolicy(), TrialSpec(f"exp-{knot}", knot=knot, pattern=pattern, seed=20001)
    )
    assert result.success, result.reason


@pytest.mark.xfail(strict=True, reason=NOT_YET)
def test_expert_ties_the_overhand_pattern_1(overhand_run):
    assert overhand_run[1].success, overhand_run[1].reason


def test_expert_marks_the_four_phases_and_ends_done(overhand_run):
    rec, result = overhand_run
    phases = [c.phase for c in rec.commands if c.phase]
    assert phases == list(mo.PHASES)
    assert rec.commands[-1].done
    assert result.steps <= 150  # <= 30 s of sim time at 5 Hz


def test_expert_keeps_the_hands_apart(overhand_run):
    rec, _ = overhand_run
    commanded = min(rb.gripper_clearance_m(c.targets) for c in rec.commands)
    observed = min(rb.gripper_clearance_m(q) for q in rec.joints)
    assert commanded >= mo.SAFETY_CLEARANCE_M
    assert observed > 0.0


def _needs_a_knotting_motion(overhand_run) -> None:
    """A negative control shows something only once the motion it cuts or reverses ties the knot;
    until then it would pass whatever happened, so it is reported as an expected failure instead."""
    if not overhand_run[1].success:
        pytest.xfail("the expert motion does not knot on seed 20000 yet, so this control shows nothing")


def test_action_3_cut_short_ties_no_knot(world, overhand_run):
    _needs_a_knotting_motion(overhand_run)
    rec = Recorder(ExpertPolicy(), stop_in_phase="action3", stop_after=1)
    result = run_trial(world, rec, TrialSpec("exp-cut", knot="overhand", pattern=1, seed=20000))
    assert rec.commands[-1].done
    assert not result.success and result.knot_found != "overhand"


def test_rope_through_the_loop_from_the_other_side_ties_no_knot(world, overhand_run):
    _needs_a_knotting_motion(overhand_run)
    result = run_trial(
        world, ExpertPolicy(other_side=True), TrialSpec("exp-other", knot="overhand", pattern=1, seed=20000)
    )
    assert not result.success and result.knot_found != "overhand"


def test_handcrafted_is_deterministic_for_a_seed(world):
    runs = []
    for _ in range(2):
        rec = Recorder(HandcraftedPolicy())
        run_trial(world, rec, TrialSpec("hc", knot="overhand", pattern=2, seed=7, max_steps=12))
        runs.append(rec.commands)
    assert len(runs[0]) == len(runs[1]) > 0
    for a, b in zip(*runs, strict=True):
        assert a.phase == b.phase and a.done == b.done
        np.testing.assert_array_equal(a.targets, b.targets)
