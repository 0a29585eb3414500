"""Key postures and the phase machine shared by the expert and the hand-crafted policy.

A knotting motion is a list of :class:`Segment` s: each moves both hands in a straight line (in
Cartesian space, one control step at a time) from where the last one ended to its two
:class:`HandPose` s, with given gripper openings, over a number of control steps. The hand-crafted
policy plays fixed segments (tuned once on the nominal state) as fixed joint targets; the expert
builds the same segments but moves their grasp points to where the privileged state says the rope is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from knotlab import robot as rb

PHASES = ("initial", "action1", "action2", "action3")

#: the hands' starting pose (the scenario's: work pose, fingers pitched 75 deg up as hooks)
START_PITCH_RAD = math.radians(75.0)
START_Z_M = rb.NOMINAL_TABLE_TOP_Z_M + 0.32
#: never let the two grippers' envelopes come closer than this (m)
SAFETY_CLEARANCE_M = 0.03


@dataclass(frozen=True)
class HandPose:
    """Where one TCP goes: position (m), pitch of the fingers above horizontal and yaw about z (rad).

    ``roll_rad`` turns the finger axis about the approach (0: finger axis horizontal)."""

    pos: tuple[float, float, float]
    pitch_rad: float = START_PITCH_RAD
    yaw_rad: float = 0.0
    roll_rad: float = 0.0

    def moved(self, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0, **kw: float) -> HandPose:
        x, y, z = self.pos
        return replace(self, pos=(x + dx, y + dy, z + dz), **kw)

    def approach(self) -> np.ndarray:
        """The approach axis (world, unit): forward turned by the yaw, raised by the pitch."""
        cp = math.cos(self.pitch_rad)
        return np.array([cp * math.cos(self.yaw_rad), cp * math.sin(self.yaw_rad), math.sin(self.pitch_rad)])

    def matrix(self, side: rb.Side) -> np.ndarray:
        """The TCP target (4x4, world) of this pose for ``side``."""
        cy, sy = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        approach = self.approach()
        horizontal = np.array([-sy, cy, 0.0]) * (1.0 if side == "left" else -1.0)
        up = np.cross(approach, horizontal)
        axis = math.cos(self.roll_rad) * horizontal + math.sin(self.roll_rad) * up
        return rb.grasp_pose(self.pos, approach, axis)


START = {
    "left": HandPose((rb.WORK_POSE.left_tcp_m[0], rb.WORK_POSE.left_tcp_m[1], START_Z_M)),
    "right": HandPose((rb.WORK_POSE.right_tcp_m[0], rb.WORK_POSE.right_tcp_m[1], START_Z_M)),
}


@dataclass(frozen=True)
class Segment:
    """Move both hands to these poses and openings (m) in ``steps`` control steps."""

    phase: str
    left: HandPose
    right: HandPose
    left_open_m: float
    right_open_m: float
    steps: int
    label: str = ""


def _lerp_pose(a: HandPose, b: HandPose, f: float) -> HandPose:
    pos = tuple(float(x + (y - x) * f) for x, y in zip(a.pos, b.pos, strict=True))
    return HandPose(
        pos,
        a.pitch_rad + (b.pitch_rad - a.pitch_rad) * f,  # type: ignore[arg-type]
        a.yaw_rad + (b.yaw_rad - a.yaw_rad) * f,
        a.roll_rad + (b.roll_rad - a.roll_rad) * f,
    )


def solve(
    left: HandPose, right: HandPose, left_open_m: float, right_open_m: float, seed_q: np.ndarray
) -> np.ndarray:
    """Both hands' poses and openings -> a 14-vector, IK seeded from ``seed_q`` (stays on its branch)."""
    q = np.array(seed_q, dtype=float)
    for side, pose in (("left", left), ("right", right)):
        sl = rb.arm_slice(side)
        res = rb.solve_ik(side, pose.matrix(side), q[sl], extra_seeds=False)
        if not res.success:
            res = rb.solve_ik(side, pose.matrix(side), q[sl])
        q[sl] = res.q_rad
    q[rb.LEFT_GRIPPER], q[rb.RIGHT_GRIPPER] = left_open_m, right_open_m
    return rb.clip_to_limits(q)


def segment_targets(
    seg: Segment,
    start_left: HandPose,
    start_right: HandPose,
    start_open: tuple[float, float],
    seed_q: np.ndarray,
) -> list[np.ndarray]:
    """The ``seg.steps`` joint targets that move from the start poses to ``seg``'s, one per control step."""
    out = []
    q = np.array(seed_q, dtype=float)
    for k in range(1, seg.steps + 1):
        f = k / seg.steps
        f = 0.5 - 0.5 * math.cos(math.pi * f)  # ease in and out: the rope is not jerked
        q = solve(
            _lerp_pose(start_left, seg.left, f),
            _lerp_pose(start_right, seg.right, f),
            start_open[0] + (seg.left_open_m - start_open[0]) * f,
            start_open[1] + (seg.right_open_m - start_open[1]) * f,
            q,
        )
        out.append(q)
    return out


class SegmentPlayer:
    """Plays segments one control step at a time; a segment may be built when it starts (the expert)
    or be given in advance (the hand-crafted program)."""

    def __init__(self, q0: np.ndarray, left: HandPose, right: HandPose, opening: tuple[float, float]):
        self.q = np.array(q0, dtype=float)
        self.left, self.right, self.opening = left, right, opening
        self._queue: list[np.ndarray] = []
        self.segment: Segment | None = None

    def start(self, seg: Segment) -> None:
        """Queue ``seg``'s targets (none for a 0-step hold: the next segment starts at once)."""
        self._queue = segment_targets(seg, self.left, self.right, self.opening, self.q)
        self.left, self.right, self.opening = seg.left, seg.right, (seg.left_open_m, seg.right_open_m)
        self.segment = seg

    @property
    def busy(self) -> bool:
        return bool(self._queue)

    def next_q(self) -> np.ndarray:
        if self._queue:
            self.q = self._queue.pop(0)
        return self.q.copy()


# ------------------------------------------------------------------ gripper openings and the creep
OPEN_M = 0.034  # open to take a rope in: wide enough for a 5 mm rope, below the 36 mm release
CLOSED_M = 0.0  # commanded closed; the hand stops at the rope
HOOK_M = 0.005  # the scenario's nearly-closed hook opening (the rope's diameter)
RELEASE_M = 0.06
APPROACH_BACK_M = 0.07  # a grab starts this far behind the rope along the approach axis
PROXIMITY_STEP_M = 0.006  # action 2 creeps forward this much per control step until the sensor sees the rope
PROXIMITY_MAX_M = 0.10  # and gives up after this much
CENTRE_ADVANCE_M = 0.018  # after the sensor's first touch: fingertip -> rope at the pads' centre


# ------------------------------------------------------------------ the overhand programme (sessions 5-7)
def _check_steps(steps: object) -> None:
    """A step-count dataclass's fields: ints, >= 1 for a move, >= 0 for a hold (``*_hold``)."""
    for name, n in vars(steps).items():
        low = 0 if name.endswith("_hold") else 1
        if not isinstance(n, int) or n < low:
            raise ValueError(f"{type(steps).__name__}.{name}: expected an int >= {low}, got {n!r}")


@dataclass(frozen=True)
class OverhandSteps:
    """How many control steps (of 0.2 s) each segment of the overhand takes: a control step costs
    48 physics steps of the 96-link rope (about 0.6 s of one CPU core), so these set the trial's
    time (docs/benchmarks.md). A hold (``*_hold``) may be given 0 steps: it is left out; a move
    needs at least one step."""

    initial_hold: int = 2
    left_close: int = 1
    left_hold: int = 4
    withdraw: int = 8
    right_open: int = 2  # at most 30 mm a step: the shed must not begin before the hand is open
    right_shed: int = 6
    # session 10: the approach, the close and the set-down take 8 steps fewer than session 9's
    # 5 / 4 / 3 / 3 / 2 + 8 (20/20 on development seeds 20040-20059). Shortened as well, the open
    # and the shed left the strand 12-16 cm high when the approach read where it hangs (grasps
    # missed), and the shed with action 1's holds lost 2 knots of 11
    # (docs/motions.md, "Session 10")
    right_around: int = 4
    right_behind: int = 3
    right_centre: int = 2
    right_close: int = 2
    set_down_hold: int = 0
    set_down: int = 6
    # session 12, the expert's only (the hand-crafted's right holds nothing to pull against): the
    # knot drawn tight between the two grasps after the set-down (:func:`tighten_segments`)
    tighten: int = 4

    def __post_init__(self) -> None:
        _check_steps(self)


#: the shipped step counts (the expert and the hand-crafted programme read them when they build a plan)
STEPS = OverhandSteps()

#: the knotting move: the left, holding the end laid in its finger gap, tips its fingers this
#: far down (past the ~-60 deg at which a set turn starts to slide) and rises a little, so its turn
#: slides off the fingertips over the end it holds; the box holds the turn's other side back
#: (docs/motions.md, "Session 5"). Straight down since session 7: -80 deg knotted 31 of 40
#: development seeds, -90 deg 37 of 40 ("Session 7")
WITHDRAW_PITCH_RAD = math.radians(-90.0)
WITHDRAW_RISE_M = 0.02
#: action 2's grasp (session 7's, shipped since session 9): the right lets go of the rope it has
#: held since the start and sheds it as the left shed
#: its turn (open, fingers tipped down, a little back and up): opened in place, the rope stayed
#: draped over a finger and followed the hand (docs/motions.md, "Session 6")
RIGHT_SHED_PITCH_RAD = math.radians(-80.0)
#: then, fingers level, it takes the strand that hangs below the knot at this height: the left arm,
#: its fingers now pointing down, stands above its hand, which leaves room there (before the
#: withdrawal, the left wrist hung where the strand is)
HANGING_GRAB_Z_M = rb.NOMINAL_TABLE_TOP_Z_M + 0.16
#: the strand below the knot is looked for among the links this close to the end (the left holds
#: the end; the knot sits a few links below it)
HANGING_SEARCH_LINKS = 16
#: the fingertip starts this far behind the strand's centre; the creep (proximity) stops where the
#: sensor sees it, or gives up at this plus HANGING_CREEP_SLACK_M
HANGING_BACK_M = 0.04
HANGING_CREEP_SLACK_M = 0.02
#: TCP -> fingertip along the approach (the sensor's ray starts at the fingertip)
TIP_FROM_TCP_M = rb.GRIPPER.fingertip_offset_m - rb.GRIPPER.tcp_offset_m
#: action 3, the set-down: the knot comes to rest low before the judge lets go (released 12 cm
#: higher it fell, and in the fall the end dropped back through the loose turn: docs/motions.md,
#: "Session 6"). Since session 8 the hands go down unequally and the right levels its fingers:
#: the turn hangs on the strand between the hands and slides down it toward the lower hand, away
#: from the end the left holds (the end through the turn by 12 links, against 9 with both hands
#: down 12 cm), and at 75 deg the right wrist, which hangs below its hand, met the table and the
#: box 4 cm down (the hand stopped 8 cm above its target and pushed the box 3 cm); level, it
#: reaches its target (docs/motions.md, "Session 8")
SET_DOWN_LEFT_M = 0.04
#: the right TCP's height at the end of the set-down (20 cm down from the start's 0.32 m)
SET_DOWN_RIGHT_Z_M = rb.NOMINAL_TABLE_TOP_Z_M + 0.12
SET_DOWN_RIGHT_PITCH_RAD = 0.0
#: the strand below the knot in the nominal state (TrialSpec(randomise=False); the expert's log of
#: `scripts/expert_dev.py --nominal --knot overhand --pattern 1`, session 9: link 84 at (0.473,
#: 0.084, 0.865)): where the hand-crafted programme goes for it (the expert reads it from the state).
#: Open loop it closes there on nothing, on every evaluation seed (docs/results.md, "Session 9")
NOMINAL_HANGING_M = (0.473, 0.084, HANGING_GRAB_Z_M)


def overhand_knot_segments(
    other_side: bool = False, withdraw_phase: str = "action2", steps: OverhandSteps | None = None
) -> list[Segment]:
    """The crossed start's knotting move (the right holds the rope, its tail laid along the left
    finger gap): action 1, the left closes on that end; then (``withdraw_phase``: action 2 in the
    shipped procedure, action 1 where action 2 is the right's grasp) it withdraws from its turn
    (fingers down, hand up), which slides the turn off the fingertips over the end.

    ``other_side`` is the negative control: the left pushes its fingers up and forward instead, so
    its turn stays on the fingers and the end never passes through it."""
    st = steps or STEPS
    left, right = START["left"], START["right"]
    if other_side:
        out, label = left.moved(dx=0.03, dz=0.04, pitch_rad=math.radians(80.0)), "left_push_other_side"
    else:
        out, label = left.moved(dz=WITHDRAW_RISE_M, pitch_rad=WITHDRAW_PITCH_RAD), "left_withdraw"
    return [
        Segment("initial", left, right, HOOK_M, CLOSED_M, st.initial_hold, "hold"),
        Segment("action1", left, right, CLOSED_M, CLOSED_M, st.left_close, "left_close"),
        Segment("action1", left, right, CLOSED_M, CLOSED_M, st.left_hold, "left_hold"),
        Segment(withdraw_phase, out, right, CLOSED_M, CLOSED_M, st.withdraw, label),
    ]


def right_shed_segments(left: HandPose, right: HandPose, steps: OverhandSteps | None = None) -> list[Segment]:
    """Action 2 begins: the right opens and tips its fingers down, so the rope it held slides off."""
    st = steps or STEPS
    shed = right.moved(dx=-0.02, dz=0.03, pitch_rad=RIGHT_SHED_PITCH_RAD)
    return [
        Segment("action2", left, right, CLOSED_M, RELEASE_M, st.right_open, "right_open"),
        Segment("action2", left, shed, CLOSED_M, RELEASE_M, st.right_shed, "right_shed"),
    ]


def hanging_pregrasp(strand: np.ndarray) -> HandPose:
    """The right TCP's pose with its fingers level (pointing +x) and its fingertip HANGING_BACK_M
    behind a point of a hanging strand, at that point's height."""
    x, y, z = (float(v) for v in strand)
    return HandPose((x - TIP_FROM_TCP_M - HANGING_BACK_M, y, z), 0.0)


def hanging_approach_segments(
    left: HandPose, strand: np.ndarray, steps: OverhandSteps | None = None
) -> list[Segment]:
    """Action 2: the open right hand goes round behind the hanging strand (level, its own side
    first, so it does not sweep through the rope) to :func:`hanging_pregrasp`."""
    st = steps or STEPS
    pre = hanging_pregrasp(strand)
    around = HandPose((pre.pos[0] - 0.04, -0.02, pre.pos[2]), 0.0)
    return [
        Segment("action2", left, around, CLOSED_M, OPEN_M, st.right_around, "right_around"),
        Segment("action2", left, pre, CLOSED_M, OPEN_M, st.right_behind, "right_behind"),
    ]


def right_close_segments(
    left: HandPose,
    right: HandPose,
    advance_m: float = 0.0,
    steps: OverhandSteps | BowSteps | None = None,
    open_m: float = OPEN_M,
) -> list[Segment]:
    """Action 2 ends: the right, open ``open_m``, advances ``advance_m`` plus CENTRE_ADVANCE_M
    (fingertip -> the rope at the pads' centre) along its approach, then closes; ``steps``' own
    ``right_centre`` / ``right_close`` counts (the overhand's or the bowknot's)."""
    st = steps or STEPS
    at = right.moved(*(right.approach() * (advance_m + CENTRE_ADVANCE_M)))
    return [
        Segment("action2", left, at, CLOSED_M, open_m, st.right_centre, "right_centre"),
        Segment("action2", left, at, CLOSED_M, CLOSED_M, st.right_close, "right_close"),
    ]


def set_down_segments(left: HandPose, right: HandPose, steps: OverhandSteps | None = None) -> list[Segment]:
    """Action 3: both hands hold still, then go down (the left SET_DOWN_LEFT_M, the right to
    SET_DOWN_RIGHT_Z_M, its fingers levelled) and set the knot between them down, where the judge
    lets go and tugs. Nothing lets go before the judge."""
    st = steps or STEPS
    return [
        Segment("action3", left, right, CLOSED_M, CLOSED_M, st.set_down_hold, "hold"),
        Segment(
            "action3",
            left.moved(dz=-SET_DOWN_LEFT_M),
            replace(right, pos=(*right.pos[:2], SET_DOWN_RIGHT_Z_M), pitch_rad=SET_DOWN_RIGHT_PITCH_RAD),
            CLOSED_M,
            CLOSED_M,
            st.set_down,
            "set_down",
        ),
    ]


#: action 3's last move (session 12, the expert): with the left holding the end and the right the
#: strand below the knot, the left rises and the right goes down this much, which draws the knot
#: tight between them before the judge lets go. Without it the knots lost at the end (a trefoil as
#: held, an unknot once freed; a slip pulled out by the tug) were 1-3 of 20 a cell (docs/results.md,
#: "Session 10"); with it the three development seeds that lost theirs kept them (docs/motions.md,
#: "Session 12")
TIGHTEN_LEFT_RISE_M = 0.04
TIGHTEN_RIGHT_DROP_M = 0.06


def tighten_segments(left: HandPose, right: HandPose, steps: OverhandSteps | None = None) -> list[Segment]:
    """Action 3 ends: both hands still closed, the left TIGHTEN_LEFT_RISE_M up and the right
    TIGHTEN_RIGHT_DROP_M down, pulling the end and the strand below the knot apart."""
    st = steps or STEPS
    return [
        Segment(
            "action3",
            left.moved(dz=TIGHTEN_LEFT_RISE_M),
            right.moved(dz=-TIGHTEN_RIGHT_DROP_M),
            CLOSED_M,
            CLOSED_M,
            st.tighten,
            "tighten",
        )
    ]


def overhand_segments(
    other_side: bool = False,
    action2_grasp: bool = True,
    hanging: tuple[float, float, float] = NOMINAL_HANGING_M,
    steps: OverhandSteps | None = None,
) -> list[Segment]:
    """The whole overhand as fixed segments (the hand-crafted programme; the expert builds the same
    moves from the state).

    Shipped since session 9 (``action2_grasp``): action 1, the left's close and its withdrawal;
    action 2, the right sheds the rope it held and takes the strand hanging below the knot at
    ``hanging``, advancing a fixed HANGING_BACK_M where the expert creeps on the proximity sensor;
    action 3, the set-down. Without it (session 8's procedure): action 1 the left's close, action
    2 its withdrawal, action 3 the set-down, the right holding the rope it held from the start
    throughout. ``steps``: each segment's control steps (default :data:`STEPS`)."""
    segs = overhand_knot_segments(other_side, "action1" if action2_grasp else "action2", steps)
    left, right = segs[-1].left, segs[-1].right
    if not action2_grasp:
        return segs + set_down_segments(left, right, steps)
    segs += right_shed_segments(left, right, steps)
    approach = hanging_approach_segments(left, np.asarray(hanging, dtype=float), steps)
    segs += approach
    segs += right_close_segments(left, approach[-1].right, advance_m=HANGING_BACK_M, steps=steps)
    return segs + set_down_segments(left, segs[-1].right, steps)


def approach_vector(pitch_rad: float) -> np.ndarray:
    """The approach axis (world) of a hand pointing forward, pitched ``pitch_rad`` up."""
    return HandPose((0.0, 0.0, 0.0), pitch_rad).approach()


# ------------------------------------------------------------------ the bowknot (session 14)
#: the bowknot's start: the left hand level (the scenario's ``bow_left_pitch_rad``), the right as
#: the overhand's (75 deg up)
BOW_LEFT_START_PITCH_RAD = 0.0
BOW_START = {"left": replace(START["left"], pitch_rad=BOW_LEFT_START_PITCH_RAD), "right": START["right"]}


def start_poses(knot: str) -> tuple[HandPose, HandPose]:
    """The hands' poses (left, right) at the start of a ``knot`` trial, as the scenario lays them."""
    start = BOW_START if knot == "bowknot" else START
    return start["left"], start["right"]


@dataclass(frozen=True)
class BowSteps:
    """Control steps (of 0.2 s) of the bowknot's segments; a hold (``*_hold``) may be 0 (left
    out), a move needs at least one step."""

    initial_hold: int = 2
    left_close: int = 1
    left_hold: int = 1
    right_level: int = 6
    right_around: int = 4
    right_behind: int = 3
    right_centre: int = 2
    right_close: int = 2
    # both withdraw at once: one after the other, the second hand's grasp slipped as it withdrew
    # (the first hand's pull on the rope), and over 8 steps a grasp slipped too (development seed
    # 20000, docs/motions.md, "The bowknot"); 20 steps changed nothing (session 13)
    withdraw: int = 12
    apart: int = 6
    final_hold: int = 2

    def __post_init__(self) -> None:
        _check_steps(self)


#: the shipped step counts of the bowknot
BOW_STEPS = BowSteps()
#: action 2 of the bowknot: the right levels its fingers and turns them this far from forward
#: toward the left hand (yaw), so it can reach in beside the level left hand (docs/motions.md,
#: "The bowknot's proximity grasp": fingers forward, yaw 0-20 deg, the right's turn fell off as
#: the hand moved back behind the strand; pointing inward the right stays 3.6-19 cm clear of the
#: left arm)
BOW_GRAB_YAW_RAD = math.radians(90.0)
#: the right opens this far for the grasp: at OPEN_M (34 mm) its own turn came into the gap
BOW_GRAB_OPEN_M = 0.020
#: it goes for the left tail's link nearest this height (on its way from the left turn down to the
#: box's top); at 0.90 m 7 of 10 development seeds bowed, at 0.92 m 9 of 10
BOW_GRAB_Z_M = rb.NOMINAL_TABLE_TOP_Z_M + 0.22
#: the left tail's links from the left end (link 0) are looked for in this index range, beside the
#: box (y in BOW_TAIL_Y_M) and above its top (z > BOW_TAIL_MIN_Z_M): the stretch from the left
#: turn over the box
BOW_TAIL_LINKS = (2, 45)
BOW_TAIL_Y_M = (-0.01, 0.12)
BOW_TAIL_MIN_Z_M = rb.NOMINAL_TABLE_TOP_Z_M + 0.11
#: the right comes from this far further back along its approach, so its fingers do not sweep
#: through the strand
BOW_AROUND_BACK_M = 0.05
#: action 3 of the bowknot: both hands tip their fingers straight down (WITHDRAW_PITCH_RAD) in
#: place, so each turn slides off its fingertips over the strand the hand holds, the right moving
#: this much outward meanwhile: without it the safety hold-back (the grippers' envelopes within 3
#: cm) dropped the rest of the withdrawal at about -67 deg and the draw-apart never ran (7 of 10
#: bows with it, against 4 of 6; docs/motions.md). Then they draw apart (the left this much
#: outward, the right out to this y), which tightens the bow before anything lets go
BOW_RIGHT_WITHDRAW_DY_M = -0.05
BOW_LEFT_APART_M = 0.06
#: how far the left rises while the right carries its turn in behind the left tail: it pulls the
#: right tail's arch taut, so the arch's leg rising to the left's fingertips does not sag onto the
#: left tail where the right closes (docs/motions.md, "The left rises during the approach": 29 of
#: 30 development seeds 20041-20070 bowed with it, against 14 of 18 on 20020-20037 without)
BOW_LEFT_LIFT_M = 0.05
BOW_RIGHT_APART_Y_M = -0.20
#: the left tail's link nearest BOW_GRAB_Z_M in the nominal state (TrialSpec(randomise=False): the
#: expert's log of `scripts/expert_dev.py --nominal --knot bowknot`, session 14: link 23 at (0.438,
#: 0.108, 0.914)): where the hand-crafted
#: programme goes for it (the expert reads it from the state)
NOMINAL_BOW_STRAND_M = (0.438, 0.108, 0.914)


def bow_grab_pregrasp(strand: np.ndarray) -> HandPose:
    """The right TCP's pose, fingers level and turned BOW_GRAB_YAW_RAD toward the left hand, its
    fingertip HANGING_BACK_M behind a point of the strand along that approach."""
    at = HandPose(tuple(float(v) for v in strand), 0.0, BOW_GRAB_YAW_RAD)  # type: ignore[arg-type]
    return at.moved(*(-at.approach() * (TIP_FROM_TCP_M + HANGING_BACK_M)))


def bowknot_start_segments(steps: BowSteps | None = None) -> list[Segment]:
    """Action 1, the left closes on the bight laid along its finger gap (the right tail's); action 2
    begins: the right levels its fingers, turned toward the left hand, opened for the grasp."""
    st = steps or BOW_STEPS
    left, right = start_poses("bowknot")
    level = right.moved(pitch_rad=0.0, yaw_rad=BOW_GRAB_YAW_RAD)
    return [
        Segment("initial", left, right, HOOK_M, HOOK_M, st.initial_hold, "hold"),
        Segment("action1", left, right, CLOSED_M, HOOK_M, st.left_close, "left_close"),
        Segment("action1", left, right, CLOSED_M, HOOK_M, st.left_hold, "left_hold"),
        Segment("action2", left, level, CLOSED_M, BOW_GRAB_OPEN_M, st.right_level, "right_level"),
    ]


def bow_approach_segments(left: HandPose, strand: np.ndarray, steps: BowSteps | None = None) -> list[Segment]:
    """Action 2: the right goes behind the left tail's ``strand`` point (from BOW_AROUND_BACK_M
    further back) to :func:`bow_grab_pregrasp`."""
    st = steps or BOW_STEPS
    pre = bow_grab_pregrasp(strand)
    back = pre.moved(*(-pre.approach() * BOW_AROUND_BACK_M))
    left = left.moved(dz=BOW_LEFT_LIFT_M)
    return [
        Segment("action2", left, back, CLOSED_M, BOW_GRAB_OPEN_M, st.right_around, "right_around"),
        Segment("action2", left, pre, CLOSED_M, BOW_GRAB_OPEN_M, st.right_behind, "right_behind"),
    ]


def bow_withdraw_segments(
    left: HandPose, right: HandPose, steps: BowSteps | None = None, withdraw: tuple[bool, bool] = (True, True)
) -> list[Segment]:
    """Action 3: both tip their fingers straight down together (the right moving outward), so each
    turn slides over the strand that hand holds (the Ian knot's two loops, each pulled through the
    other's), then they draw apart and hold.

    ``withdraw`` (left, right) is for the negative controls: a hand that does not withdraw keeps
    its pitch. The left kept level keeps its turn on its fingers, so its bight is never passed
    through it (no bow); the right kept level still loses its turn over its strand in the
    draw-apart (measured, session 14), so it controls nothing."""
    st = steps or BOW_STEPS
    down = {"pitch_rad": WITHDRAW_PITCH_RAD}
    out_l = left.moved(**down) if withdraw[0] else left
    out_r = right.moved(dy=BOW_RIGHT_WITHDRAW_DY_M, **(down if withdraw[1] else {}))
    apart_l = out_l.moved(dy=BOW_LEFT_APART_M)
    apart_r = out_r.moved(dy=BOW_RIGHT_APART_Y_M - out_r.pos[1])
    return [
        Segment("action3", out_l, out_r, CLOSED_M, CLOSED_M, st.withdraw, "withdraw"),
        Segment("action3", apart_l, apart_r, CLOSED_M, CLOSED_M, st.apart, "apart"),
        Segment("action3", apart_l, apart_r, CLOSED_M, CLOSED_M, st.final_hold, "hold"),
    ]


def bowknot_segments(
    strand: tuple[float, float, float] = NOMINAL_BOW_STRAND_M,
    steps: BowSteps | None = None,
    withdraw: tuple[bool, bool] = (True, True),
) -> list[Segment]:
    """The whole bowknot as fixed segments (the hand-crafted programme; the expert builds the same
    moves from the state, creeping on the proximity sensor where this advances a fixed
    HANGING_BACK_M): :func:`bowknot_start_segments`, the right's approach to the left tail at
    ``strand`` and its close, :func:`bow_withdraw_segments`."""
    st = steps or BOW_STEPS
    segs = bowknot_start_segments(st)
    left = segs[-1].left
    approach = bow_approach_segments(left, np.asarray(strand, dtype=float), st)
    segs += approach
    left = approach[-1].left
    segs += right_close_segments(left, approach[-1].right, HANGING_BACK_M, st, BOW_GRAB_OPEN_M)
    return segs + bow_withdraw_segments(left, segs[-1].right, st, withdraw)
