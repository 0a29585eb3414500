"""The knot judge: success decided from the rope's physical centreline alone.

Procedure (docs/judge.md): both hands let go and open; collision between the rope and the whole
robot is switched off, so that no knot can live around a finger; the rope settles; it is read;
it is tugged (overhand: its own end links pulled apart; bowknot: its two loops pulled apart, which
tightens a real bow); it is read again. Never from the script's progress or the phase reached.

- overhand success: the rope reads trefoil as the hands still hold it and again freed before the tug
  (the judge's release and tug test a knot, they may not tie one), and the tugged rope's knot
  determinant is 3 (Alexander polynomial t^2 - t + 1),
  under every closure of its open ends and with the tips cut off (``topology.robust_knot``);
- bowknot success: after the tug the rope is a slip knot (the whole rope unknotted, the piece from
  an end to a loop's apex knotted) with two loops standing clear of the knot core.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from knotlab import robot as rb
from knotlab.messages import Result, TrialSpec
from knotlab.topology import (
    CLOSURES,
    KnotReport,
    SlipReport,
    TopologyError,
    analyse,
    robust_knot,
    slip_knot_test,
)

from .rope import Rope, tug


@dataclass(frozen=True)
class JudgeSettings:
    """The judge's procedure and thresholds (SI units)."""

    open_s: float = 0.3  # time for the hands to open before the robot is taken out of the way
    settle_s: float = 0.5  # the freed rope settles before it is read
    tug_force_n: float = 10.0  # inside what the rope model holds without passing through itself
    tug_speed_m_s: float = 0.3
    tug_duration_s: float = 0.6
    tug_hold_s: float = 0.6
    bow_tug_force_n: float = 3.0  # a bow's loops are pulled gently, as one dresses a shoelace bow
    loop_clear_m: float = 0.03  # a loop stands clear when its apex is this far outside the core
    core_contact_m: float = 0.0125  # rope points closer than this (not neighbours) form the knot core
    projections: int = 9
    # A knot must read the same under all three closures of the open ends, whole and with this many
    # points cut off each end (3 points = 4.5 cm of the default rope): a reading that rests on where
    # a tip lies is no knot (topology.robust_knot; measured: docs/judge.md, "Ends").
    end_trim_points: int = 3


class JudgedWorld(Protocol):
    spec: TrialSpec | None
    rope: Rope | None
    robot: int
    client: int
    sim_time_s: float

    def release_all(self) -> None: ...
    def hold_step(self) -> None: ...


@dataclass(frozen=True)
class Loop:
    """A stretch of rope that leaves the knot core and comes back to it."""

    start: int
    end: int
    apex: int
    clearance_m: float  # apex distance outside the core radius


def knot_core(points: np.ndarray, contact_m: float, min_gap: int = 4) -> tuple[np.ndarray, float] | None:
    """Centre and radius of the knot core (points touching a non-neighbouring stretch), or None."""
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    idx = np.arange(len(points))
    far_apart = np.abs(idx[:, None] - idx[None, :]) > min_gap
    touching = np.any((d < contact_m) & far_apart, axis=1)
    if not touching.any():
        return None
    core = points[touching]
    centre = core.mean(axis=0)
    radius = max(float(np.max(np.linalg.norm(core - centre, axis=1))), 0.01)
    return centre, radius


def find_loops(points: np.ndarray, contact_m: float) -> list[Loop]:
    """Loops of the rope: stretches between two core visits that are not the rope's ends."""
    core = knot_core(points, contact_m)
    if core is None:
        return []
    centre, radius = core
    dist = np.linalg.norm(points - centre, axis=1)
    inside = dist <= radius
    loops = []
    i, n = 0, len(points)
    while i < n:
        if inside[i]:
            i += 1
            continue
        j = i
        while j < n and not inside[j]:
            j += 1
        if i > 0 and j < n:  # both ends of this stretch touch the core: a loop, not a tail
            apex = i + int(np.argmax(dist[i:j]))
            loops.append(Loop(i, j - 1, apex, float(dist[apex] - radius)))
        i = j
    return loops


def _slip(
    line: np.ndarray, loops: list[Loop], settings: JudgeSettings, seed: int, closure: str = "sphere"
) -> SlipReport:
    """The slip-knot test cut at each loop's apex (the rope's middle runs under the box, so the point
    farthest from the line between the ends is no bight); the first apex that shows a slip wins."""
    reports = []
    for lp in sorted(loops, key=lambda lp: -lp.clearance_m):
        if 0 < lp.apex < len(line) - 1:
            reports.append(
                slip_knot_test(
                    line, apex_index=lp.apex, projections=settings.projections, seed=seed, closure=closure
                )
            )
            if reports[-1].is_slip:
                return reports[-1]
    if reports:
        return reports[0]
    return slip_knot_test(line, projections=settings.projections, seed=seed, closure=closure)


def _knot_name(report: KnotReport, slip: bool, loops_clear: int) -> str:
    if slip:
        return "bow" if loops_clear >= 2 else "slip"
    return {"unknot": "none", "trefoil": "overhand"}.get(report.knot, report.knot)


def judge_rope(
    world: JudgedWorld, settings: JudgeSettings, observer: Callable[[str], None] | None = None
) -> Result:
    """Run the judge's procedure on ``world`` and return the Result (steps and wall time left 0).
    ``observer(moment)`` is called at "before_tug" and "after_tug" (pictures, analysis).

    A centreline whose projections are all degenerate (strands passing through each other) is
    judged a failure with reason ``unreadable_rope``, never a crash.
    """
    try:
        return _judge(world, settings, observer or (lambda moment: None))
    except TopologyError as exc:
        assert world.spec is not None
        line = world.rope.centreline() if world.rope is not None else np.zeros((0, 3))
        return Result(
            trial_id=world.spec.trial_id,
            success=False,
            knot_found="unreadable",
            reason=f"unreadable_rope: {exc}",
            sim_time_s=world.sim_time_s,
            centreline_m=line.astype(np.float32),
        )


def _judge(world: JudgedWorld, settings: JudgeSettings, observer: Callable[[str], None]) -> Result:
    assert world.spec is not None and world.rope is not None
    spec, rope = world.spec, world.rope
    # the rope as the robot hands it over, still held: an overhand must already read trefoil here,
    # so that no knot made by the judge's own release or tug counts (docs/judge.md, "Made by the judge")
    held = (
        analyse(rope.centreline(), projections=settings.projections, seed=spec.seed)
        if spec.knot == "overhand"
        else None
    )
    world.release_all()
    if hasattr(world, "_servo"):
        servo = world._servo  # type: ignore[attr-defined]
        servo[rb.LEFT_GRIPPER] = servo[rb.RIGHT_GRIPPER] = rb.GRIPPER.max_opening_m
    dt = float(world.config.physics.time_step_s)  # type: ignore[attr-defined]
    for _ in range(int(round(settings.open_s / dt))):
        world.hold_step()
    rope.set_collision_with(world.robot, False)
    for _ in range(int(round(settings.settle_s / dt))):
        world.hold_step()
    observer("before_tug")
    before_line = rope.centreline()
    before = analyse(before_line, projections=settings.projections, seed=spec.seed)
    loops_before = find_loops(before_line, settings.core_contact_m)
    before_slip = _slip(before_line, loops_before, settings, spec.seed)

    if spec.knot == "bowknot" and len(loops_before) >= 2:
        a, b = sorted(loops_before, key=lambda lp: -lp.clearance_m)[:2]
        links = (min(a.apex, rope.params.links - 1), min(b.apex, rope.params.links - 1))
        force = settings.bow_tug_force_n
    else:
        links, force = (0, -1), settings.tug_force_n
    report = tug(
        world.client,
        rope,
        force,
        settings.tug_speed_m_s,
        settings.tug_duration_s,
        hold_s=settings.tug_hold_s,
        time_step_s=dt,
        links=links,
        step=world.hold_step,
    )
    observer("after_tug")
    line = rope.centreline()
    after = analyse(line, projections=settings.projections, seed=spec.seed)
    loops = find_loops(line, settings.core_contact_m)
    after_slip = _slip(line, loops, settings, spec.seed)
    loops_clear = sum(1 for lp in loops if lp.clearance_m >= settings.loop_clear_m)
    # a reading must not rest on where an open end lies: checked only for a knot that would count
    robust = (
        robust_knot(line, trim=settings.end_trim_points, projections=settings.projections, seed=spec.seed)
        if spec.knot == "overhand" and after.knot == "trefoil"
        else None
    )
    slip_everywhere = (
        spec.knot == "bowknot"
        and after_slip.is_slip
        and all(_slip(line, loops, settings, spec.seed, c).is_slip for c in CLOSURES if c != "sphere")
    )
    end_artifact = made_by_judge = False
    if spec.knot == "overhand":
        # determinant 3 alone would also pass other knots: name the trefoil by its polynomial, and
        # only when no closure or trimmed tip reads otherwise
        end_artifact = robust is not None and robust.knot != "trefoil"
        # the judge tests a knot, it may not tie one: freeing the rope from the fingers (collision
        # off) can leave an end inside a turn that lay round them (measured: the crossed start held
        # still for 10 s read unknot while held, trefoil freed and after the tug), so the rope must
        # read trefoil as the hands held it; and freed, before the tug (a precaution: the tug is to
        # tighten a knot, not to draw an end through a loop)
        assert held is not None
        made_by_judge = after.knot == "trefoil" and (held.knot != "trefoil" or before.knot != "trefoil")
        success = after.knot == "trefoil" and not end_artifact and not made_by_judge
        if made_by_judge:
            reason = (
                f"the judge made the knot (held rope {held.knot}, freed rope {before.knot} before the tug): "
                "no knot was tied"
            )
        elif end_artifact and robust is not None:
            readings = ", ".join(f"{k} {v}" for k, v in robust.readings.items())
            reason = f"the trefoil reading rests on where an end lies ({readings})"
        elif success:
            reason = "overhand knot held the tug (trefoil, determinant 3)"
        elif before.knot == "trefoil":
            reason = f"knot lost in the tug (trefoil -> {after.knot}, determinant {after.determinant})"
        else:
            reason = f"no overhand knot (determinant {after.determinant})"
    else:
        end_artifact = bool(after_slip.is_slip) and not slip_everywhere
        success = bool(after_slip.is_slip) and slip_everywhere and loops_clear >= 2
        if end_artifact:
            reason = "the slip-knot reading rests on one closure of the open ends"
        elif success:
            reason = "bow held the tug (slip knot with two clear loops)"
        elif before_slip.is_slip and not after_slip.is_slip:
            reason = "bow lost in the tug"
        elif after_slip.is_slip:
            reason = f"slip knot with {loops_clear} clear loop(s), a bow needs 2"
        else:
            reason = f"no slip knot (whole rope determinant {after.determinant})"
    return Result(
        trial_id=spec.trial_id,
        success=bool(success),
        knot_found="judge-made"
        if made_by_judge
        else "end-artifact"
        if end_artifact
        else _knot_name(after, bool(after_slip.is_slip), loops_clear),
        reason=reason,
        sim_time_s=world.sim_time_s,
        invariants={
            "held": held.to_dict() if held is not None else None,
            "before_tug": {**before.to_dict(), "slip": bool(before_slip.is_slip), "loops": len(loops_before)},
            "after_tug": {
                **after.to_dict(),
                "slip": bool(after_slip.is_slip),
                "loops": len(loops),
                "loops_clear": loops_clear,
                "cut": after_slip.cut.to_dict(),
                "robust": robust.to_dict() if robust is not None else None,
                "slip_under_every_closure": slip_everywhere,
            },
        },
        tug={
            "links": list(report.pulled_links),
            "force_n": force,
            "max_penetration_m": report.max_penetration_m,
            "max_joint_gap_m": report.max_joint_gap_m,
            "end_distance_m": report.end_distance_m,
            "slack_m": report.slack_m,
        },
        centreline_m=line.astype(np.float32),
    )
