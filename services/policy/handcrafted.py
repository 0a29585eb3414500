"""The hand-crafted baseline (the paper's): the expert's key postures as FIXED joint targets.

One programme per knot and overhand pattern, built once and played open loop: no state, no
proximity feedback. The overhand is :func:`motions.overhand_segments`: the expert's moves without
its grasp check and retries, action 2 going for the strand where it hangs in the nominal state and
advancing a fixed distance; the bowknot is :func:`motions.bowknot_segments`: the expert's moves
without its grasp checks, action 2 going for the left tail where it lies in the nominal state and
advancing a fixed distance.
Deterministic: the same spec gives the same commands.
"""

from __future__ import annotations

import functools

import numpy as np

from knotlab.messages import Command, Observation, TrialSpec

from . import motions as mo
from .base import Policy, PolicyError


@functools.lru_cache(maxsize=8)
def program(knot: str, pattern: int | None) -> tuple[tuple[str, np.ndarray], ...]:
    """The fixed (phase, 14 joint targets) sequence of a knot and pattern, from the start posture."""
    if not (knot == "bowknot" or (knot == "overhand" and pattern in (1, 2, 3))):
        raise PolicyError(f"handcrafted: no programme for {(knot, pattern)}")
    left, right = mo.start_poses(knot)
    q0 = mo.solve(left, right, mo.HOOK_M, mo.HOOK_M, mo.rb.HOME_Q)
    player = mo.SegmentPlayer(q0, left, right, (mo.HOOK_M, mo.HOOK_M))
    out: list[tuple[str, np.ndarray]] = []
    # the overhand is the same for every pattern: the grasp points lie on the rope laid by the right
    # hand; the bowknot goes for the left tail where it lies in the nominal state
    for seg in mo.overhand_segments() if knot == "overhand" else mo.bowknot_segments():
        player.start(seg)
        while player.busy:
            out.append((seg.phase, player.next_q()))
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
