"""The scripted knotting policies, judged only by the world's judge (docs/motions.md).

The overhand (the crossed start) and the bowknot (the crossed bights) tie judged knots: their rates
are measured on the evaluation seeds in docs/results.md; here a few development seeds keep one real
success of each in the suite, asserted as a count with a margin, and the negative controls run on
seeds that knot.
"""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import numpy as np
import pytest

from knotlab import robot as rb
from knotlab.inproc import run_trial
from knotlab.messages import Command, Event, Observation, Result, State, TrialSpec
from knotlab.policy import motions as mo
from knotlab.policy.base import Perturbation, PolicyError, make_policy
from knotlab.policy.expert import ExpertPolicy
from knotlab.policy.handcrafted import HandcraftedPolicy
from knotlab.sim.scenario import SceneGeometry
from knotlab.sim.world import World, WorldConfig

# real knot trials: a module-scoped fixture runs four (about 40 s of one core each since action 2's
# grasp), and its time counts against the first test that asks for it
pytestmark = pytest.mark.timeout(1200)

#: development seeds on which the expert's pattern-1 overhand knotted on the reference machine
#: (docs/motions.md, "Session 6"); picked to keep a real success in the suite, not to measure a rate
OVERHAND_SEEDS = (20000, 20001, 20002, 20003)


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


class OverhandRun(NamedTuple):
    """One pattern-1 trial of the expert, kept for the tests that read it."""

    seed: int
    recorder: Recorder
    result: Result
    events: list[Event]  # the sim's events
    links: int  # the rope's link count


@pytest.fixture(scope="module")
def overhand_runs(world) -> list[OverhandRun]:
    runs = []
    for seed in OVERHAND_SEEDS:
        rec, events = Recorder(ExpertPolicy()), []
        spec = TrialSpec(f"exp-oh1-{seed}", knot="overhand", pattern=1, seed=seed)
        result = run_trial(world, rec, spec, events=events)
        runs.append(OverhandRun(seed, rec, result, events, world.rope.params.links))
    return runs


@pytest.fixture(scope="module")
def overhand_run(overhand_runs):
    return overhand_runs[0].recorder, overhand_runs[0].result


@pytest.fixture(scope="module")
def knotting_seed(overhand_runs):
    """A seed on which the expert knots here: the negative controls cut or reverse its motion."""
    for run in overhand_runs:
        if run.result.success:
            return run.seed
    pytest.xfail("the expert knotted on none of the development seeds, so the controls show nothing")


# Slow: full trials of what the evaluation measures (docs/results.md), run with `pytest -m slow`.
@pytest.mark.slow
@pytest.mark.parametrize("pattern", [2, 3])
def test_expert_ties_the_overhand_patterns_2_and_3(world, pattern):
    results = [
        run_trial(world, ExpertPolicy(), TrialSpec(f"exp-oh{pattern}-{s}", pattern=pattern, seed=s))
        for s in OVERHAND_SEEDS[:2]
    ]
    assert any(r.success for r in results), [r.reason for r in results]


def test_expert_ties_the_overhand_pattern_1(overhand_runs):
    # all 4 knotted on the reference machine (session 6, about 85% of development seeds); at least 2
    # asserted, a margin for other machines' chaotic physics
    outcomes = {run.seed: (run.result.success, run.result.reason) for run in overhand_runs}
    assert sum(ok for ok, _ in outcomes.values()) >= 2, outcomes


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


def test_the_withdrawal_cut_short_ties_no_knot(world, knotting_seed):
    # the judge after the first step of the withdrawal (action 1: the close, 4 steps' hold, then the
    # withdrawal): the turn is still on the fingers, the end not through it
    rec = Recorder(ExpertPolicy(), stop_in_phase="action1", stop_after=6)
    result = run_trial(world, rec, TrialSpec("exp-cut", knot="overhand", pattern=1, seed=knotting_seed))
    assert rec.commands[-1].done
    assert not result.success and result.knot_found != "overhand", result.reason


class _NoWithdrawal(ExpertPolicy):
    """The overhand programme with the left staying in its turn instead of withdrawing: the rest
    (the close on the end, action 2's grasp, the set-down of action 3) as it is."""

    def reset(self, spec):
        super().reset(spec)
        stay = mo.START["left"]
        self.plan = [
            replace(s, left=stay) if isinstance(s, mo.Segment) and s.phase != "initial" else s
            for s in self.plan
        ]


def test_the_set_down_alone_ties_no_knot(world, knotting_seed):
    # action 3 lowers the hands with what they hold; without the withdrawal before it, no knot
    rec = Recorder(_NoWithdrawal())
    result = run_trial(world, rec, TrialSpec("exp-stay", knot="overhand", pattern=1, seed=knotting_seed))
    phases = {c.phase for c in rec.commands if c.phase}
    assert phases == set(mo.PHASES)  # the programme ran to its end, set-down included
    assert not result.success and result.knot_found != "overhand", result.reason


@pytest.mark.parametrize("action2_grasp", [False, True])
def test_action_3_sets_the_knot_down_with_both_hands(action2_grasp):
    segs = mo.overhand_segments(action2_grasp=action2_grasp)
    labels = [s.label for s in segs]
    withdraw = segs[labels.index("left_withdraw")]
    assert withdraw.phase == ("action1" if action2_grasp else "action2")
    if action2_grasp:
        assert labels.index("left_withdraw") < labels.index("right_close") < labels.index("set_down")
    last = segs[-1]
    assert last.label == "set_down" and last.phase == "action3" and segs[-2].phase == "action3"
    for side in ("left", "right"):
        before, after = getattr(segs[-2], side).pos, getattr(last, side).pos
        assert after[:2] == pytest.approx(before[:2])
        assert after[2] < before[2]
    # the right lower than the left (the turn slides down the strand away from the end), levelled
    assert last.left.pos[2] == pytest.approx(segs[-2].left.pos[2] - mo.SET_DOWN_LEFT_M)
    assert last.right.pos[2] == pytest.approx(mo.SET_DOWN_RIGHT_Z_M)
    assert last.right.pos[2] < last.left.pos[2]
    assert last.right.pitch_rad == pytest.approx(mo.SET_DOWN_RIGHT_PITCH_RAD)
    assert last.left_open_m == last.right_open_m == mo.CLOSED_M  # nothing lets go before the judge


def test_overhand_step_counts_are_checked_and_a_zero_hold_is_left_out():
    with pytest.raises(ValueError, match="OverhandSteps.withdraw"):
        mo.OverhandSteps(withdraw=0)
    with pytest.raises(ValueError, match="OverhandSteps.right_close"):
        mo.OverhandSteps(right_close=2.5)  # type: ignore[arg-type]
    held = mo.OverhandSteps(set_down_hold=3)
    assert mo.OverhandSteps(set_down_hold=0).set_down_hold == 0
    # the programme takes exactly the steps it is given: a 0-step hold adds no joint target
    targets = {}
    for hold in (0, 3):
        steps = replace(held, set_down_hold=hold)
        player = mo.SegmentPlayer(rb.HOME_Q, mo.START["left"], mo.START["right"], (mo.HOOK_M, mo.HOOK_M))
        n = 0
        for seg in mo.overhand_segments(steps=steps):
            player.start(seg)
            while player.busy:
                player.next_q()
                n += 1
        targets[hold] = n
    assert targets[3] - targets[0] == 3
    # every segment's steps but the tighten, which only the expert plays (it pulls between two grasps)
    assert targets[0] == sum(vars(replace(held, set_down_hold=0)).values()) - held.tighten


def test_the_turn_pushed_up_instead_of_withdrawn_ties_no_knot(world, knotting_seed):
    result = run_trial(
        world,
        ExpertPolicy(other_side=True),
        TrialSpec("exp-other", knot="overhand", pattern=1, seed=knotting_seed),
    )
    assert not result.success and result.knot_found != "overhand", result.reason


def test_the_turn_wound_the_other_way_ties_no_knot(knotting_seed):
    # the end passes through a turn of the other chirality: the same move leaves the rope unknotted
    scene = replace(SceneGeometry(), overhand_left_turn_mirrored=False)
    w = World(WorldConfig(scene=scene))
    try:
        result = run_trial(
            w, ExpertPolicy(), TrialSpec("exp-chiral", knot="overhand", pattern=1, seed=knotting_seed)
        )
    finally:
        w.close()
    assert not result.success and result.knot_found != "overhand", result.reason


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


# ------------------------------------------------------------------ action 2's proximity-guided grasp
# (session 7's grasp, shipped since session 9 with the 2.2 m handed-over stretch: docs/motions.md)
def _drive_expert(proximity_at_mm: float | None, grasps: bool, steps: int = 200):
    """The expert's overhand fed synthetic observations (joints = its own last targets) and a still
    rope hanging straight down below the left hand: the fingertip sensor answers 0.5 once the
    right has crept ``proximity_at_mm`` (never with None); the right's close makes a grasp only if
    ``grasps``. Returns the expert and the labels of the segments it played, one per step."""
    expert = ExpertPolicy(action2_grasp=True)
    spec = TrialSpec("synthetic", knot="overhand", pattern=1, seed=0)
    expert.reset(spec)
    rope = np.zeros((85, 3), dtype=np.float32)
    rope[:, :] = (0.45, 0.0, 0.71)  # lying on the table
    rope[69:] = [(0.52, 0.15, z) for z in np.linspace(0.76, 1.0, 16)]
    q = mo.solve(mo.START["left"], mo.START["right"], mo.HOOK_M, mo.CLOSED_M, rb.HOME_Q)
    labels, proximity = [], 0.0
    for step in range(steps):
        seg = expert.player.segment if expert.player else None
        label = seg.label if seg else ""
        right_held = 70 if grasps and label in ("right_close", "hold", "set_down", "tighten") else -1
        expert.observe_state(
            State("synthetic", step, 0.2 * step, rope_points_m=rope, grasped_link=[84, right_held])
        )
        proximity = (
            0.5
            if proximity_at_mm is not None
            and label == "right_creep"
            and expert.creep_m * 1000 >= proximity_at_mm
            else 0.0
        )
        cmd = expert.act(Observation("synthetic", step, 0.2 * step, joints=q, proximity=proximity))
        labels.append(expert.player.segment.label if expert.player.segment else "")
        if cmd.done:
            return expert, labels
        q = cmd.targets
    raise AssertionError(f"the expert did not finish in {steps} steps: {labels}")


def test_action_2_creeps_until_the_proximity_sensor_sees_the_rope():
    expert, labels = _drive_expert(proximity_at_mm=12.0, grasps=True)
    # the sensor answers after two 6 mm creep steps: the creep stops there and the hand closes
    assert labels.count("right_creep") == 2, labels
    first_close = labels.index("right_centre")
    assert labels[first_close - 1] == "right_creep"
    # both hands holding, the knot is drawn tight between them last
    assert "right_back_off" not in labels and labels[-1] == "tighten"
    assert labels.count("tighten") >= mo.STEPS.tighten and labels.index("tighten") > labels.index("set_down")
    assert any("proximity 0.50 after 12 mm" in line for line in expert.log), expert.log


def test_the_tighten_follows_only_the_action_2_grasp():
    # session 8's procedure (the right on the rope it held from the start) keeps its measured end
    spec = TrialSpec("plan", knot="overhand", pattern=1, seed=0)
    plans = {}
    for grasp in (True, False):
        expert = ExpertPolicy(action2_grasp=grasp)
        expert.reset(spec)
        plans[grasp] = expert.plan
    assert any(getattr(item, "__name__", "") == "_plan_tighten" for item in plans[True])
    assert not any(getattr(item, "__name__", "") == "_plan_tighten" for item in plans[False])


def test_action_2_gives_up_the_creep_when_the_sensor_sees_nothing():
    expert, labels = _drive_expert(proximity_at_mm=None, grasps=True)
    limit = round((mo.HANGING_BACK_M + mo.HANGING_CREEP_SLACK_M) / mo.PROXIMITY_STEP_M)
    assert labels.count("right_creep") == limit, labels


def test_action_2_backs_off_and_tries_again_after_a_missed_grasp():
    # the state says the right holds nothing after its close: it backs off and goes again, twice
    # at most, then carries on with action 3 (the judge decides)
    expert, labels = _drive_expert(proximity_at_mm=12.0, grasps=False)
    assert labels.count("right_back_off") > 0
    assert expert.right_retries == 2
    # the right holding nothing has nothing to pull against: no tighten after the set-down
    assert labels[-1] == "set_down" and "tighten" not in labels
    assert any(line.startswith("no tighten") for line in expert.log), expert.log


def test_the_action_2_grasp_takes_the_strand_below_the_knot(overhand_runs):
    # real physics, the pattern-1 trials above: the right sheds its rope and then holds a link of
    # the strand hanging below the knot (a grasp made after action 2 began); 12 of 12 development
    # seeds on the reference machine (session 7), at least half asserted
    taken = []
    for run in overhand_runs:
        began = next(e.step for e in run.events if e.kind == "phase" and e.name == "action2")
        made = [
            e.detail["link"]
            for e in run.events
            if e.kind == "grasp" and e.name == "made" and e.detail.get("side") == "right" and e.step >= began
        ]
        taken.append(bool(made) and made[-1] >= run.links - mo.HANGING_SEARCH_LINKS - 2)
    assert sum(taken) >= len(taken) // 2, taken


#: development seeds on which the expert's bowknot (the proximity grasp) was judged a bow on the
#: reference machine (session 14, docs/motions.md "The bowknot's proximity grasp"; again with the
#: left's 5 cm rise, session 15: `scripts/bow_variants.py --seeds 20000,20005`); picked to keep a
#: real success in the suite
BOW_SEEDS = (20000, 20005)


@pytest.fixture(scope="module")
def bow_runs(world):
    runs = []
    for seed in BOW_SEEDS:
        events: list = []
        result = run_trial(
            world, ExpertPolicy(), TrialSpec(f"exp-bow-{seed}", knot="bowknot", seed=seed), events=events
        )
        runs.append((seed, result, events))
    return runs


def test_expert_ties_the_bowknot(bow_runs):
    # 2 of 2 on the reference machine; at least 1 asserted, a margin for other machines' physics
    outcomes = {seed: (r.success, r.knot_found, r.reason) for seed, r, _ in bow_runs}
    assert sum(ok for ok, _, _ in outcomes.values()) >= 1, outcomes
    for _, r, _ in bow_runs:
        if r.success:  # a bow is a slip knot already as the hands hold it, not made by the judge
            assert r.invariants["held"]["slip"] and r.knot_found == "bow"
    # action 2 is the proximity-guided grasp: the right closed on the left tail (links from the
    # left end, before the left turn) after its fingertip sensor saw the rope
    for _, _, events in bow_runs:
        made = [
            e.detail["link"]
            for e in events
            if e.kind == "grasp" and e.name == "made" and e.detail.get("side") == "right"
        ]
        assert made and made[-1] < mo.BOW_TAIL_LINKS[1], made


def test_the_bowknot_with_one_bight_not_passed_is_no_bow(world, bow_runs):
    # the left keeps its fingers level (it does not withdraw), so its turn stays on its fingers and
    # the bight it holds is never passed through it: no bow, on a seed that bowed (session 14:
    # no slip knot at all on 20000 and 20005). The right kept level instead still bowed: the
    # draw-apart pulls its turn off its fingertips over the strand it holds
    seed = next((s for s, r, _ in bow_runs if r.success), None)
    if seed is None:
        pytest.xfail("no bow on the development seeds here, so the control shows nothing")
    result = run_trial(
        world,
        ExpertPolicy(bow_withdraw=(False, True)),
        TrialSpec(f"bow-one-{seed}", knot="bowknot", seed=seed),
    )
    assert not result.success and result.knot_found != "bow", result.reason


def _drive_bow_expert(
    right_grasps: list[int],
    proximity_at_mm: float = 18.0,
    steps: int = 200,
    expert: ExpertPolicy | None = None,
):
    """The expert's bowknot fed synthetic observations: a still rope whose left tail runs from the
    left hand down over the box (links 10-40), the fingertip sensor answering 0.5 once the right
    has crept ``proximity_at_mm``; each close of the right (in turn, per close) holds the link of
    ``right_grasps`` (-1: nothing). Returns the expert, the segments' labels and the right's poses."""
    expert = expert or ExpertPolicy()
    expert.reset(TrialSpec("synthetic-bow", knot="bowknot", seed=0))
    rope = np.zeros((120, 3), dtype=np.float32)
    rope[:, :] = (0.45, 0.0, 0.71)
    rope[10:41] = np.linspace((0.44, 0.15, 1.0), (0.44, -0.04, 0.82), 31)
    q = mo.solve(*mo.start_poses("bowknot"), mo.HOOK_M, mo.HOOK_M, rb.HOME_Q)
    labels, poses, closes, held, label = [], [], 0, -1, ""
    for step in range(steps):
        seg = expert.player.segment if expert.player else None
        previous, label = label, seg.label if seg else ""
        if label == "right_close" and previous != "right_close":
            held = right_grasps[min(closes, len(right_grasps) - 1)]  # what this close takes
            closes += 1
        elif label in ("right_reopen", "right_back_off"):
            held = -1
        expert.observe_state(
            State("synthetic-bow", step, 0.2 * step, rope_points_m=rope, grasped_link=[100, held])
        )
        proximity = 0.5 if label == "right_creep" and expert.creep_m * 1000 >= proximity_at_mm else 0.0
        cmd = expert.act(Observation("synthetic-bow", step, 0.2 * step, joints=q, proximity=proximity))
        labels.append(expert.player.segment.label if expert.player.segment else "")
        poses.append(expert.player.right)
        if cmd.done:
            return expert, labels, poses
        q = cmd.targets
    raise AssertionError(f"the expert did not finish in {steps} steps: {labels}")


def test_the_bowknot_grasp_creeps_along_the_inward_fingers_and_refuses_the_wrong_strand():
    # the right's first close takes link 100 (the right tail's bight, which the left holds): not
    # its strand, so it backs off and goes again; the second takes the left tail's link 25
    expert, labels, poses = _drive_bow_expert([100, 25])
    assert labels.count("right_back_off") > 0 and expert.right_retries == 1
    assert any("not its strand" in line for line in expert.log), expert.log
    assert expert.log[-1] == "right holds link 25 after 1 retries"
    # the creep runs along the fingers turned toward the left hand (+y), 6 mm a step
    creeps = [p for p, lab in zip(poses, labels, strict=True) if lab == "right_creep"]
    assert len(creeps) >= 2
    step = np.subtract(creeps[1].pos, creeps[0].pos)
    assert step[1] == pytest.approx(mo.PROXIMITY_STEP_M, abs=1e-6) and abs(step[0]) < 1e-6
    # action 3 follows: both withdraw and draw apart, nothing opened before the end
    assert labels[-1] == "hold" and "withdraw" in labels and "apart" in labels


def _creeps(labels: list[str], poses: list) -> list[list[np.ndarray]]:
    """The right's positions in each run of creep steps, in order."""
    runs: list[list[np.ndarray]] = []
    for i, (label, pose) in enumerate(zip(labels, poses, strict=True)):
        if label == "right_creep":
            if i == 0 or labels[i - 1] != "right_creep":
                runs.append([])
            runs[-1].append(np.array(pose.pos))
    return runs


def test_a_recovery_demonstration_aims_its_first_grasp_beside_the_strand_then_true():
    # miss_m: the first approach and creep go 5 cm beside the strand (square to the approach,
    # level); the close takes nothing; the retry is aimed where the unperturbed expert aims
    true_expert, true_labels, true_poses = _drive_bow_expert([-1, 25])
    miss_expert, miss_labels, miss_poses = _drive_bow_expert([-1, 25], expert=ExpertPolicy(miss_m=0.05))
    true_runs, miss_runs = _creeps(true_labels, true_poses), _creeps(miss_labels, miss_poses)
    assert len(true_runs) == len(miss_runs) == 2 and miss_expert.right_retries == 1
    offset = miss_runs[0][0] - true_runs[0][0]
    assert np.linalg.norm(offset) == pytest.approx(0.05, abs=1e-6) and abs(offset[2]) < 1e-9
    approach = true_runs[0][1] - true_runs[0][0]
    assert abs(float(np.dot(offset, approach))) < 1e-9
    np.testing.assert_allclose(miss_runs[1], true_runs[1], atol=1e-9)
    assert miss_expert.log[-1] == "right holds link 25 after 1 retries"


def test_a_recovery_demonstration_misses_its_first_grasp_and_takes_the_strand_after(world):
    # real physics, the bowknot cut short after the retry: the world reads the miss from the
    # fingers (closed on nothing, opened again) and the retry takes the left tail (session 16:
    # seed 20000 missed at step 31 and took link 24 at step 46); a miss on every seed, a recovery
    # on at least one asserted
    recovered = []
    for seed in BOW_SEEDS:
        events: list = []
        spec = TrialSpec(f"recovery-{seed}", knot="bowknot", seed=seed, max_steps=52)
        run_trial(world, ExpertPolicy(miss_m=0.05), spec, events=events)
        right = [e for e in events if e.kind == "grasp" and e.detail.get("side") == "right"]
        misses = [e.step for e in right if e.name == "missed"]
        assert misses, [(e.step, e.name) for e in right]
        made = [e.detail["link"] for e in right if e.name == "made" and e.step > misses[0]]
        recovered.append(bool(made) and made[0] < mo.BOW_TAIL_LINKS[1])
    assert sum(recovered) >= 1, recovered


def test_perturbed_demonstrations_are_refused_out_of_range_or_for_another_policy():
    with pytest.raises(ValueError, match="miss_m"):
        ExpertPolicy(miss_m=0.5)
    with pytest.raises(ValueError, match="noise_rad"):
        ExpertPolicy(noise_rad=-0.01)
    with pytest.raises(PolicyError, match="handcrafted"):
        make_policy("handcrafted", perturb=Perturbation(miss_m=0.05))
    assert isinstance(make_policy("expert", perturb=Perturbation(miss_m=0.05)), ExpertPolicy)


def test_arm_noise_knocks_the_arms_off_the_plan_and_back_and_leaves_the_grippers_alone():
    # noise_rad: each target is the plan's plus fresh noise on the 12 arm joints (the plan itself
    # is not moved, so the next target brings the arm back), the same for the same seed
    spec = TrialSpec("noise", knot="overhand", pattern=1, seed=20000)
    q0 = mo.solve(mo.START["left"], mo.START["right"], mo.HOOK_M, mo.CLOSED_M, rb.HOME_Q)

    def targets(expert: ExpertPolicy) -> np.ndarray:
        expert.reset(spec)
        out = []
        for step in range(6):
            obs = Observation("noise", step, 0.2 * step, joints=q0, proximity=0.0)
            out.append(expert.act(obs).targets)
        return np.array(out)

    plain, noisy = targets(ExpertPolicy()), targets(ExpertPolicy(noise_rad=0.02))
    grippers = [rb.gripper_index(side) for side in rb.SIDES]
    diff = noisy - plain
    np.testing.assert_array_equal(diff[:, grippers], 0.0)
    arm_diff = np.delete(diff, grippers, axis=1)
    assert 0.01 < float(arm_diff.std()) < 0.03 and np.all(arm_diff != 0.0)
    np.testing.assert_array_equal(targets(ExpertPolicy(noise_rad=0.02)), noisy)


def test_bow_step_counts_are_checked_and_the_handcrafted_plays_the_experts_moves():
    with pytest.raises(ValueError, match="BowSteps.withdraw"):
        mo.BowSteps(withdraw=0)

    def targets(steps: mo.BowSteps) -> int:
        player = mo.SegmentPlayer(rb.HOME_Q, *mo.start_poses("bowknot"), (mo.HOOK_M, mo.HOOK_M))
        n = 0
        for seg in mo.bowknot_segments(steps=steps):
            player.start(seg)
            while player.busy:
                player.next_q()
                n += 1
        return n

    # the programme takes exactly the steps it is given: a 0-step hold adds no joint target
    n = targets(mo.BOW_STEPS)
    assert n == sum(vars(mo.BOW_STEPS).values())
    assert n - targets(mo.BowSteps(final_hold=0)) == mo.BOW_STEPS.final_hold
    from knotlab.policy.handcrafted import program

    prog = program("bowknot", None)
    assert len(prog) == n
    assert [p for p, _ in prog][:: n - 1] == ["initial", "action3"]


@pytest.mark.parametrize("knot", ["overhand", "bowknot"])
def test_the_policies_start_poses_are_the_scenarios(knot):
    # the expert and the hand-crafted programme move from motions.start_poses(knot); the world
    # starts the robot at scenario.initial_posture(geometry, knot): the bowknot's left hand level
    from knotlab.sim.scenario import initial_posture

    q = initial_posture(SceneGeometry(), knot)
    for side, pose in zip(rb.SIDES, mo.start_poses(knot), strict=True):
        T = rb.fk(side, q[rb.arm_slice(side)], "tcp")
        assert np.allclose(T[:3, 3], pose.pos, atol=1e-3), side
        assert np.allclose(T[:3, 2], pose.approach(), atol=1e-3), side
    assert mo.start_poses("bowknot")[0].pitch_rad != mo.start_poses("overhand")[0].pitch_rad
