"""The hand-crafted baseline (the paper's): the expert's key postures as FIXED joint targets.

One programme per knot and overhand pattern, built once and played open loop: no state, no
proximity feedback. The overhand is :func:`motions.overhand_segments`: the expert's moves without
its grasp check and retries; the bowknot is the Ian-knot programme from the grasp points the expert
finds in the nominal state (``motions.NOMINAL_GRABS``), action 2 advancing a fixed distance.
Deterministic: the same spec gives the same commands.
"""

from __future__ import annotations

import functools

import numpy as np

from knotlab.messages import Command, Observation, TrialSpec

from . import motions as mo
from .base import Policy, PolicyError

FIXED_CREEP_M = 0.03  # action 2's advance toward the hanging rope, as tuned on the nominal state


@functools.lru_cache(maxsize=8)
def program(knot: str, pattern: int | None) -> tuple[tuple[str, np.ndarray], ...]:
    """The fixed (phase, 14 joint targets) sequence of a knot and pattern, from the start posture."""
    key = (knot, pattern if knot == "overhand" else None)
    if key not in mo.NOMINAL_GRABS and not (knot == "overhand" and pattern in (1, 2, 3)):
        raise PolicyError(f"handcrafted: no programme for {key}")
    q0 = mo.solve(mo.START["left"], mo.START["right"], mo.HOOK_M, mo.HOOK_M, mo.rb.HOME_Q)
    player = mo.SegmentPlayer(q0, mo.START["left"], mo.START["right"], (mo.HOOK_M, mo.HOOK_M))
    out: list[tuple[str, np.ndarray]] = []

    def play(segs: list[mo.Segment]) -> None:
        for seg in segs:
            player.start(seg)
            while player.busy:
                out.append((seg.phase, player.next_q()))

    if knot == "overhand":
        # the same for every pattern: the grasp points lie on the rope laid by the right hand
        play(mo.overhand_segments())
        for _, q in out:
            q.setflags(write=False)
        return tuple(out)
    grabs = mo.NOMINAL_GRABS[key]
    play([mo.Segment("initial", mo.START["left"], mo.START["right"], mo.HOOK_M, mo.HOOK_M, 2, "hold")])
    play(mo.cross_segments())
    play(mo.left_grab_segments(np.array(grabs.lying_m), player.right))
    play([mo.shed_segment(player.left, player.right)])
    play(mo.right_reach_segments(player.left, np.array(grabs.hanging_m)))
    a = mo.approach_vector(player.right.pitch_rad)
    at = player.right.moved(*(a * (FIXED_CREEP_M + mo.CENTRE_ADVANCE_M)))
    play(
        [
            mo.Segment("action2", player.left, at, mo.CLOSED_M, mo.OPEN_M, 5, "right_in"),
            mo.Segment("action2", player.left, at, mo.CLOSED_M, mo.CLOSED_M, 3, "right_close"),
        ]
    )
    play(mo.pull_apart_segments(player.left, player.right))
    for _, q in out:
        q.setflags(write=False)
    return tuple(out)


class HandcraftedPolicy(Policy):
    """Plays the fixed programme of the spec's knot and pattern, then says done."""

    name = "handcrafted"

    def reset(self, spec: TrialSpec) -> None:
        spec = spec.validated()
        self.program = program(spec.knot, spec.pattern)
        self.i = 0
        self.phase = ""

    def act(self, obs: Observation) -> Command:
        if self.i >= len(self.program):
            return Command(obs.trial_id, obs.step, self.program[-1][1].copy(), done=True)
        phase, q = self.program[self.i]
        self.i += 1
        mark = phase if phase != self.phase else ""
        self.phase = phase
        return Command(obs.trial_id, obs.step, q.copy(), phase=mark)
