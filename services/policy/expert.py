"""The privileged expert: the programmes of :mod:`.motions` adapted to the privileged rope state.

Overhand (the crossed start, docs/motions.md "Sessions 5-9"): action 1, the left closes on the end
lying in its finger gap (if the state says it holds nothing it opens and closes again, at most
``GRASP_RETRIES`` times) and withdraws from its turn, which ties the knot; action 2 is the paper's
grasp: the right sheds the rope it held and takes the strand hanging below the knot; it reads
where that strand is from the state, goes round behind it and creeps toward it, re-aimed at every
control step, until its fingertip sensor sees the rope (closed on the proximity value), then
closes, and backs off and tries again if the state says it missed; action 3, the set-down, then
(session 12) the knot drawn tight between the two grasps if both hands hold the rope. Shipped
since session 9 (with the 2.2 m handed-over stretch, ``SceneGeometry.handover_base_length_m``).
``action2_grasp=False`` is session 8's procedure: the right holds the rope it held from the start
throughout, and action 2 is the withdrawal (no grasp). ``steps`` gives the overhand's control
steps per segment (:class:`~.motions.OverhandSteps`, default ``motions.STEPS``).
Bowknot (session 14: docs/motions.md, "The bowknot's proximity grasp"): action 1, the left (level)
closes on the right tail's bight laid along its finger gap (checked from the state, closed again if
it missed); action 2 is the paper's grasp: the right levels its fingers, turned toward the left
hand, reads from the state where the left tail runs from the left turn over the box, goes behind
its link nearest the grab height and creeps toward it along its fingers, re-aimed at every step,
until its fingertip sensor sees the rope, then closes; if the state says it holds nothing or
another strand (the right tail's bight, its own turn) it backs off and tries again; action 3, both
tip their fingers straight down together, which slides each turn over the strand that hand holds,
and draw apart.

It knows the world only through Observations and the privileged State (never ``knotlab.sim``).
Safety: no target is sent that brings the two grippers' envelopes closer than
:data:`~.motions.SAFETY_CLEARANCE_M` (``knotlab.robot.gripper_clearance_m``); such a target is held
back and, if it keeps coming, its segment is skipped.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from knotlab import robot as rb
from knotlab.messages import Command, Observation, State, TrialSpec

from . import motions as mo
from .base import Policy

#: a grasp (the left's on the end, the right's in action 2, the bowknot's closes) is tried again this often
GRASP_RETRIES = 2
#: the farthest a recovery demonstration's first approach is aimed beside the strand (m)
MAX_MISS_M = 0.10
#: the largest std of a perturbed demonstration's noise on the arm joints (rad)
MAX_NOISE_RAD = 0.1
#: the arm joints' places among the 14 targets (the grippers are left alone)
_ARM = np.array([i for i, name in enumerate(rb.JOINT_NAMES) if not name.endswith("_gripper")])


class ExpertPolicy(Policy):
    """The scripted knotting motions adapted to the privileged state (see docs/motions.md)."""

    name = "expert"
    privileged = True

    def __init__(
        self,
        safety_m: float = mo.SAFETY_CLEARANCE_M,
        other_side: bool = False,
        action2_grasp: bool = True,
        steps: mo.OverhandSteps | None = None,
        bow_steps: mo.BowSteps | None = None,
        bow_withdraw: tuple[bool, bool] = (True, True),
        miss_m: float = 0.0,
        noise_rad: float = 0.0,
    ):
        if not 0.0 <= miss_m <= MAX_MISS_M:
            raise ValueError(f"miss_m: expected 0 to {MAX_MISS_M} m, got {miss_m}")
        if not 0.0 <= noise_rad <= MAX_NOISE_RAD:
            raise ValueError(f"noise_rad: expected 0 to {MAX_NOISE_RAD} rad, got {noise_rad}")
        # perturbed demonstrations (issue 12): Gaussian noise of this std on every arm joint target
        # sent (not on the grippers, not on the plan): the next step's target is the plan's again,
        # so the recording shows the arm knocked off the path and brought back to it, the states a
        # learned policy's own small errors lead it to (seeded by the trial's seed)
        self.noise_rad = noise_rad
        self.safety_m = safety_m
        # recovery demonstrations (issue 12): action 2's first approach aimed this far beside the
        # strand (``_missed``), so that its close takes nothing and the state-checked
        # retry, aimed true, shows the re-approach a learned policy needs after a missed grasp
        self.miss_m = miss_m
        self.steps = steps or mo.STEPS  # the overhand's control steps per segment
        self.bow_steps = bow_steps or mo.BOW_STEPS
        # the bowknot's negative controls: a hand (left, right) that does not withdraw passes no bight
        self.bow_withdraw = bow_withdraw
        self.other_side = other_side  # the negative control: the rope passes the loop from the other side
        # action 2's proximity-guided grasp by the right (shipped since session 9); False: session
        # 8's procedure, the right holding the rope it held from the start throughout
        self.action2_grasp = action2_grasp
        self.spec: TrialSpec | None = None

    def reset(self, spec: TrialSpec) -> None:
        self.spec = spec
        self.bow = spec.knot == "bowknot"  # the grasp check, its opening and retry follow the knot
        self.state: State | None = None
        self.player: mo.SegmentPlayer | None = None
        self.phase = ""
        self.log: list[str] = []
        self.held_back = 0
        self.min_clearance_m = float("inf")
        self.creep_m = 0.0
        self.done = False
        self.retries = 0
        self.right_retries = 0
        self.hanging_link = -1
        self._obs: Observation | None = None
        self._noise = np.random.default_rng([spec.seed, 0x6E6F6973])  # "nois": apart from the world's
        if spec.knot == "overhand":
            segs = mo.overhand_knot_segments(
                self.other_side, "action1" if self.action2_grasp else "action2", self.steps
            )
            left, right = segs[-1].left, segs[-1].right
            # after the close and its hold: the grasp check (and retries) before the withdrawal;
            # what follows is built from the state as it is reached
            self.plan = [*segs[:3], self._check_close("left", "action1"), segs[3]]
            if self.action2_grasp:
                self.plan += [
                    *mo.right_shed_segments(left, right, self.steps),
                    self._plan_hanging_approach,
                    self._creep(self._hanging_aim, mo.HANGING_BACK_M + mo.HANGING_CREEP_SLACK_M),
                    self._plan_hanging_close,
                    self._check_right_grasp,
                ]
            self.plan.append(lambda: mo.set_down_segments(self.player.left, self.player.right, self.steps))  # type: ignore[union-attr]
            if self.action2_grasp:
                # session 12's tighten pulls the end against the strand the grasp took; session 8's
                # procedure (the right on the rope it held from the start) stays as it was measured
                self.plan.append(self._plan_tighten)
            return
        # the bowknot (session 14): action 1 the left's close (checked), action 2 the right's
        # proximity-guided grasp of the left tail, action 3 both withdraw and draw apart
        segs = mo.bowknot_start_segments(self.bow_steps)
        self.plan = [
            *segs[:3],
            self._check_close("left", "action1"),
            segs[3],
            self._plan_bow_approach,
            self._creep(self._bow_aim, mo.HANGING_BACK_M + mo.HANGING_CREEP_SLACK_M),
            self._plan_bow_close,
            self._check_right_grasp,
            lambda: mo.bow_withdraw_segments(
                self.player.left, self.player.right, self.bow_steps, self.bow_withdraw
            ),  # type: ignore[union-attr]
        ]

    def observe_state(self, state: State) -> None:
        self.state = state

    # ------------------------------------------------------------------ adaptive segments
    def _rope(self) -> np.ndarray:
        assert self.state is not None, "the expert needs the privileged state"
        return np.asarray(self.state.rope_points_m, dtype=float)

    def _check_close(self, side: rb.Side, phase: str) -> Callable[[], list[mo.Segment]]:
        """A plan item after a close of the rope lying in ``side``'s gap (the overhand's left, both
        of the bowknot's): if the state says it holds nothing, open a little and close again, at
        most ``GRASP_RETRIES`` times (counted in ``retries`` for the left, ``right_retries`` for the
        right)."""
        i = rb.SIDES.index(side)
        counter = "retries" if side == "left" else "right_retries"

        def check() -> list[mo.Segment]:
            assert self.state is not None and self.player is not None
            held, tries = self.state.grasped_link[i], getattr(self, counter)
            if held >= 0 or tries >= GRASP_RETRIES:
                self.log.append(f"{side} holds link {held} after {tries} retries")
                return []
            setattr(self, counter, tries + 1)
            left, right = self.player.left, self.player.right
            openings = list(self.player.opening)
            openings[i] = mo.HOOK_M + 0.003
            again = list(self.player.opening)
            again[i] = mo.CLOSED_M
            return [
                mo.Segment(phase, left, right, *openings, 1, f"{side}_reopen"),
                mo.Segment(phase, left, right, *again, 3, f"{side}_close_again"),
                check,  # type: ignore[list-item]
            ]

        return check

    def _missed(self, point: np.ndarray, approach: np.ndarray) -> np.ndarray:
        """``point``, or while the first approach of a recovery demonstration is under way, the
        point ``miss_m`` beside it: horizontal, square to the ``approach``, on the right-hand side
        of it (the overhand's approach runs +x: away from the left hand; the bowknot's runs toward
        the left hand: away from the body)."""
        if self.miss_m <= 0.0 or self.right_retries > 0:
            return point
        aside = np.array([approach[1], -approach[0], 0.0])  # the right's side of the approach
        norm = float(np.linalg.norm(aside))
        return point if norm < 1e-9 else point + self.miss_m * aside / norm

    def _plan_hanging_approach(self) -> list[mo.Segment]:
        """Action 2: go round behind the strand hanging below the knot (read from the state: of the
        links near the end, the one nearest the grab height)."""
        pts = self._rope()
        assert self.player is not None
        first = len(pts) - mo.HANGING_SEARCH_LINKS
        near = pts[first:-2]
        self.hanging_link = first + int(np.argmin(np.abs(near[:, 2] - mo.HANGING_GRAB_Z_M)))
        self.log.append(f"hanging link {self.hanging_link} at {np.round(pts[self.hanging_link], 3)}")
        return mo.hanging_approach_segments(self.player.left, self._hanging_point(pts), self.steps)

    def _hanging_point(self, pts: np.ndarray) -> np.ndarray:
        return self._missed(pts[self.hanging_link], mo.hanging_pregrasp(pts[self.hanging_link]).approach())

    def _hanging_aim(self) -> mo.HandPose:
        """Where the creep toward the hanging strand starts from, re-read at every step: behind the
        link where the state says it is now (it swings)."""
        return mo.hanging_pregrasp(self._hanging_point(self._rope()))

    def _creep(self, aim: Callable[[], mo.HandPose] | None, limit_m: float) -> Callable[[], list[mo.Segment]]:
        """A plan item, action 2's creep: one PROXIMITY_STEP_M a control step along the right's
        approach, over when the fingertip sensor sees the rope or after ``limit_m``. From where the
        hand is when it begins, in a straight line; with ``aim``, from the pose it gives at every
        step (the ray re-aimed at the rope)."""
        limit_steps = round(limit_m / mo.PROXIMITY_STEP_M)
        start: list[mo.HandPose] = []

        def step() -> list[mo.Segment]:
            assert self.player is not None and self._obs is not None
            if not start:
                start.append(self.player.right)
                self.creep_m = 0.0
            done = round(self.creep_m / mo.PROXIMITY_STEP_M)
            if self._obs.proximity > 0.0 or done >= limit_steps:
                self.log.append(f"proximity {self._obs.proximity:.2f} after {self.creep_m * 1000:.0f} mm")
                return []
            self.creep_m = (done + 1) * mo.PROXIMITY_STEP_M
            base = aim() if aim is not None else start[0]
            pose = base.moved(*(base.approach() * self.creep_m))
            left_open, right_open = self.player.opening
            return [
                mo.Segment("action2", self.player.left, pose, left_open, right_open, 1, "right_creep"),
                step,  # type: ignore[list-item]
            ]

        return step

    def _plan_hanging_close(self) -> list[mo.Segment]:
        assert self.player is not None
        return mo.right_close_segments(self.player.left, self.player.right, steps=self.steps)

    def _plan_tighten(self) -> list[mo.Segment]:
        """Action 3's last move: the knot drawn tight between the two grasps, if the state says both
        hands hold the rope (a hand that holds nothing has nothing to pull against)."""
        assert self.state is not None and self.player is not None
        held = list(self.state.grasped_link)
        if min(held) < 0:
            self.log.append(f"no tighten: the hands hold links {held}")
            return []
        return mo.tighten_segments(self.player.left, self.player.right, self.steps)

    def _plan_bow_approach(self) -> list[mo.Segment]:
        """Action 2 of the bowknot: go behind the left tail where it runs from the left turn over
        the box (read from the state: of those links, the one nearest the grab height)."""
        pts = self._rope()
        assert self.player is not None
        lo, hi = mo.BOW_TAIL_LINKS
        y0, y1 = mo.BOW_TAIL_Y_M
        near = [
            i
            for i in range(lo, min(hi, len(pts)))
            if y0 <= pts[i][1] <= y1 and pts[i][2] > mo.BOW_TAIL_MIN_Z_M
        ]
        if not near:  # the tail is not where the start lays it: go for the nearest of its links anyway
            near = list(range(lo, min(hi, len(pts))))
        self.hanging_link = min(near, key=lambda i: abs(pts[i][2] - mo.BOW_GRAB_Z_M))
        self.log.append(f"left tail's link {self.hanging_link} at {np.round(pts[self.hanging_link], 3)}")
        return mo.bow_approach_segments(self.player.left, self._bow_point(pts), self.bow_steps)

    def _bow_point(self, pts: np.ndarray) -> np.ndarray:
        return self._missed(pts[self.hanging_link], mo.bow_grab_pregrasp(pts[self.hanging_link]).approach())

    def _bow_aim(self) -> mo.HandPose:
        """Where the bowknot's creep starts from, re-read at every step: behind the left tail's link."""
        return mo.bow_grab_pregrasp(self._bow_point(self._rope()))

    def _plan_bow_close(self) -> list[mo.Segment]:
        assert self.player is not None
        return mo.right_close_segments(
            self.player.left, self.player.right, steps=self.bow_steps, open_m=mo.BOW_GRAB_OPEN_M
        )

    def _right_holds_its_strand(self, held: int) -> bool:
        """Whether the right's grasp is the one action 2 is for: the overhand's, any rope (the
        strand below the knot is the only one there); the bowknot's, the left tail (not the right
        tail's bight the left holds, nor its own turn)."""
        if self.bow:
            return 0 <= held < mo.BOW_TAIL_LINKS[1]
        return held >= 0

    def _check_right_grasp(self) -> list[mo.Segment]:
        """Action 2's close made no grasp (the state's grasped link is -1) or took the wrong strand:
        open, back off along the approach and go for the strand again (at most ``GRASP_RETRIES``
        times)."""
        assert self.state is not None and self.player is not None
        held = self.state.grasped_link[1]
        if self._right_holds_its_strand(held) or self.right_retries >= GRASP_RETRIES:
            self.log.append(f"right holds link {held} after {self.right_retries} retries")
            return []
        self.log.append(f"right holds link {held}: not its strand, again")
        self.right_retries += 1
        left, right = self.player.left, self.player.right
        opening = mo.BOW_GRAB_OPEN_M if self.bow else mo.OPEN_M
        back = right.moved(*(-right.approach() * (mo.CENTRE_ADVANCE_M + mo.HANGING_BACK_M)))
        return [
            mo.Segment("action2", left, right, mo.CLOSED_M, opening, 1, "right_reopen"),
            mo.Segment("action2", left, back, mo.CLOSED_M, opening, 3, "right_back_off"),
            self._plan_grasp_retry,  # type: ignore[list-item]
        ]

    def _plan_grasp_retry(self) -> list[mo.Segment]:
        assert self.player is not None
        bow = self.bow
        aim = self._bow_aim if bow else self._hanging_aim
        opening = mo.BOW_GRAB_OPEN_M if bow else mo.OPEN_M
        return [
            mo.Segment("action2", self.player.left, aim(), mo.CLOSED_M, opening, 3, "right_behind"),
            self._creep(aim, mo.HANGING_BACK_M + mo.HANGING_CREEP_SLACK_M),  # type: ignore[list-item]
            self._plan_bow_close if bow else self._plan_hanging_close,  # type: ignore[list-item]
            self._check_right_grasp,  # type: ignore[list-item]
        ]

    # ------------------------------------------------------------------ stepping
    def _next_segment(self, obs: Observation) -> bool:
        """Start the next segment of the plan; False when the plan is over."""
        assert self.player is not None
        while self.plan:
            item = self.plan.pop(0)
            segs = item() if callable(item) else [item]
            if not segs:
                continue
            self.plan[:0] = segs[1:]
            self.player.start(segs[0])
            if self.player.busy:  # a 0-step hold queues nothing
                return True
        return False

    def act(self, obs: Observation) -> Command:
        assert self.spec is not None
        self._obs = obs
        if self.player is None:
            self.player = mo.SegmentPlayer(
                obs.joints, *mo.start_poses(self.spec.knot), (mo.HOOK_M, mo.HOOK_M)
            )
        pl = self.player
        if not pl.busy and not self._next_segment(obs):
            return Command(obs.trial_id, obs.step, pl.q.copy(), done=True)
        previous = pl.q.copy()
        q = pl.next_q()
        clearance = rb.gripper_clearance_m(q)
        if clearance < self.safety_m:
            # never close in on the other hand: hold back; a segment that keeps asking is dropped
            self.held_back += 1
            pl.q = previous
            pl._queue.clear()
            q = previous
            clearance = rb.gripper_clearance_m(q)
        if self.noise_rad > 0.0:
            noisy = q.copy()
            noisy[_ARM] += self._noise.normal(0.0, self.noise_rad, len(_ARM))
            noisy = np.clip(noisy, rb.JOINT_LOWER, rb.JOINT_UPPER)
            noisy_clearance = rb.gripper_clearance_m(noisy)
            if noisy_clearance >= self.safety_m:  # never knocked toward the other hand
                q, clearance = noisy, noisy_clearance
        self.min_clearance_m = min(self.min_clearance_m, clearance)
        seg_phase = pl.segment.phase if pl.segment else "initial"
        phase = seg_phase if seg_phase != self.phase else ""
        self.phase = seg_phase
        return Command(obs.trial_id, obs.step, q, phase=phase)
