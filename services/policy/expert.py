"""The privileged expert: the programmes of :mod:`.motions` adapted to the privileged rope state.

Overhand (the crossed start, docs/motions.md "Session 5"): the left closes on the end lying in its
finger gap, and if the state says it holds nothing it opens and closes again (at most
``GRASP_RETRIES`` times); then it withdraws from its turn. Bowknot: the Ian-knot programme with its
grasp points read from the rope's true link positions and the right hand's creep in action 2 closed
on the proximity sensor (it ties nothing yet).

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

RIGHT_TAIL_LINKS = 14  # the last links of the rope hang from the right hand as its tail
GRASP_RETRIES = 2  # the overhand's close on the handed-over end is tried again this often
LYING_BELOW_RIGHT_TCP_M = 0.10  # action 1 grabs the right tail this far below the right hand


class ExpertPolicy(Policy):
    """Scripted Ian-knot motion adapted to the privileged state (see docs/motions.md)."""

    name = "expert"
    privileged = True

    def __init__(self, safety_m: float = mo.SAFETY_CLEARANCE_M, other_side: bool = False):
        self.safety_m = safety_m
        self.other_side = other_side  # the negative control: the rope passes the loop from the other side
        self.spec: TrialSpec | None = None

    def reset(self, spec: TrialSpec) -> None:
        self.spec = spec
        self.state: State | None = None
        self.player: mo.SegmentPlayer | None = None
        self.phase = ""
        self.log: list[str] = []
        self.held_back = 0
        self.min_clearance_m = float("inf")
        self.creep_m = 0.0
        self.done = False
        self.retries = 0
        if spec.knot == "overhand":
            segs = mo.overhand_segments(other_side=self.other_side)
            # after the close and its hold: the grasp check (and retries) before the withdrawal
            self.plan = [*segs[:3], self._check_left_grasp, *segs[3:]]
            return
        # the programme: Segments, or callables that build segments from the state when reached
        self.plan: list[mo.Segment | Callable[[], list[mo.Segment]]] = [
            mo.Segment("initial", mo.START["left"], mo.START["right"], mo.HOOK_M, mo.HOOK_M, 2, "hold"),
            *mo.cross_segments(),
            self._plan_left_grab,
            lambda: [mo.shed_segment(self.player.left, self.player.right, self.other_side)],  # type: ignore[union-attr]
            self._plan_right_reach,
            "creep",  # type: ignore[list-item]
            self._plan_right_close,
            lambda: mo.pull_apart_segments(self.player.left, self.player.right),  # type: ignore[union-attr]
        ]

    def observe_state(self, state: State) -> None:
        self.state = state

    # ------------------------------------------------------------------ adaptive segments
    def _rope(self) -> np.ndarray:
        assert self.state is not None, "the expert needs the privileged state"
        return np.asarray(self.state.rope_points_m, dtype=float)

    def _check_left_grasp(self) -> list[mo.Segment]:
        """The overhand's close made no grasp (the state's grasped link is -1): open, close again."""
        assert self.state is not None and self.player is not None
        if self.state.grasped_link[0] >= 0 or self.retries >= GRASP_RETRIES:
            self.log.append(f"left holds link {self.state.grasped_link[0]} after {self.retries} retries")
            return []
        self.retries += 1
        left, right = self.player.left, self.player.right
        return [
            mo.Segment("action1", left, right, mo.HOOK_M + 0.003, mo.HOOK_M, 1, "left_reopen"),
            mo.Segment("action1", left, right, mo.CLOSED_M, mo.HOOK_M, 3, "left_close_again"),
            self._check_left_grasp,  # type: ignore[list-item]
        ]

    def _plan_left_grab(self) -> list[mo.Segment]:
        pts = self._rope()
        assert self.player is not None
        tail = pts[-RIGHT_TAIL_LINKS:]
        z_want = self.player.right.pos[2] - LYING_BELOW_RIGHT_TCP_M
        order = np.argsort(np.abs(tail[:, 2] - z_want))
        # adapt: the nearest tail link at the wanted height whose grab keeps the hands apart
        for i in order[:6]:
            segs = mo.left_grab_segments(tail[i], self.player.right)
            q = mo.solve(segs[1].left, segs[1].right, mo.OPEN_M, mo.HOOK_M, self.player.q)
            if rb.gripper_clearance_m(q) >= self.safety_m:
                self.log.append(
                    f"lying link {len(pts) - RIGHT_TAIL_LINKS + int(i)} at {np.round(tail[i], 3)}"
                )
                return segs
        self.log.append("no safe lying grab; action 1 skipped")
        return []

    def _plan_right_reach(self) -> list[mo.Segment]:
        pts = self._rope()
        assert self.player is not None
        end = pts[-1]
        self.hanging = end
        self.log.append(f"hanging end at {np.round(end, 3)}")
        return mo.right_reach_segments(self.player.left, end)

    def _plan_right_close(self) -> list[mo.Segment]:
        assert self.player is not None
        a = mo.approach_vector(self.player.right.pitch_rad)
        at = self.player.right.moved(*(a * mo.CENTRE_ADVANCE_M))
        return [
            mo.Segment("action2", self.player.left, at, mo.CLOSED_M, mo.OPEN_M, 3, "right_centre"),
            mo.Segment("action2", self.player.left, at, mo.CLOSED_M, mo.CLOSED_M, 3, "right_close"),
        ]

    # ------------------------------------------------------------------ stepping
    def _next_segment(self, obs: Observation) -> bool:
        """Start the next segment of the plan; False when the plan is over."""
        assert self.player is not None
        while self.plan:
            item = self.plan.pop(0)
            if item == "creep":
                self.creep_m = 0.0
                self._creeping = True
                return True
            segs = item() if callable(item) else [item]
            if not segs:
                continue
            self.plan[:0] = segs[1:]
            self.player.start(segs[0])
            return True
        return False

    def act(self, obs: Observation) -> Command:
        assert self.spec is not None
        if self.player is None:
            self.player = mo.SegmentPlayer(
                obs.joints, mo.START["left"], mo.START["right"], (mo.HOOK_M, mo.HOOK_M)
            )
            self._creeping = False
        pl = self.player
        if getattr(self, "_creeping", False):
            # action 2: creep along the approach axis until the fingertip sensor sees the rope
            if obs.proximity > 0.0 or self.creep_m >= mo.PROXIMITY_MAX_M:
                self.log.append(f"proximity {obs.proximity:.2f} after {self.creep_m * 1000:.0f} mm")
                self._creeping = False
            else:
                a = mo.approach_vector(pl.right.pitch_rad)
                pl.start(
                    mo.Segment(
                        "action2",
                        pl.left,
                        pl.right.moved(*(a * mo.PROXIMITY_STEP_M)),
                        pl.opening[0],
                        pl.opening[1],
                        1,
                        "creep",
                    )
                )
                self.creep_m += mo.PROXIMITY_STEP_M
        if not pl.busy and not getattr(self, "_creeping", False) and not self._next_segment(obs):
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
        self.min_clearance_m = min(self.min_clearance_m, clearance)
        seg_phase = pl.segment.phase if pl.segment else "initial"
        phase = seg_phase if seg_phase != self.phase else ""
        self.phase = seg_phase
        return Command(obs.trial_id, obs.step, q, phase=phase)
