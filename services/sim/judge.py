"""The knot judge: success decided from the rope's physical centreline alone.

Procedure (docs/judge.md): both hands let go and open; collision between the rope and the whole
robot is switched off, so that no knot can live around a finger; the rope settles; it is read;
it is tugged (overhand: its own end links pulled apart; bowknot: its two loops pulled apart, which
tightens a real bow); it is read again. Never from the script's progress or the phase reached.

- overhand success: the rope reads trefoil as the hands still hold it and again freed before the tug
  (the judge's release and tug test a knot, they may not tie one), and the tugged rope's knot
  determinant is 3 (Alexander polynomial t^2 - t + 1),
  under every closure of its open ends and with the tips cut off (``topology.robust_knot``);
- bowknot success: a bow is a slip knot slipped from both ends: the whole rope unknotted, while
  cut inside one bight the piece from the first end is knotted and cut inside the other the piece
  from the last end is (two bights, each pulled through the other's turn: the Ian knot's bow), each
  bight at least ``bight_min_m`` of rope; so as the hands still hold it (the judge may not make
  one), and after the tug of the two bights apart, under every closure of the open ends. A slipped
  overhand (one bight) is a slip knot, not a bow, also when its standing part runs round the box.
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
    SlippedEnds,
    TopologyError,
    analyse,
    robust_knot,
    slipped_ends,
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
    # a bight is at least this much rope slipped from its end. Not every run of slipped cuts is a
    # bight: the rope of a turn that another end's bight passes through reads slipped from the far
    # end when cut inside it (16 cm of it, measured: a slipped overhand held with the other hand's
    # turn still on its fingers), while the bows' bights hold 32-100 cm (docs/judge.md, "Bows").
    # Sessions 1-10 asked a loop's apex to stand 3 cm outside the knot core, the points touching a
    # non-neighbouring stretch; that core swallowed the bights of bows lying on the table
    bight_min_m: float = 0.20
    bight_stride: int = 2  # cut points scanned for slips (every second point: 4 cm of rope)
    bight_projections: int = 5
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


def _ends(line: np.ndarray, settings: JudgeSettings, seed: int, closure: str = "sphere") -> SlippedEnds:
    return slipped_ends(line, settings.bight_stride, settings.bight_projections, seed, closure)


def _bights(ends: SlippedEnds, spacing_m: float, settings: JudgeSettings) -> list[tuple[int, int]]:
    """The bights standing clear: a run of slipped cut points per end at least ``bight_min_m`` long."""
    runs = [ends.bight("first"), ends.bight("last")]
    return [
        r
        for r in runs
        if r is not None and (r[1] - r[0] + settings.bight_stride) * spacing_m >= settings.bight_min_m
    ]


def _apex(run: tuple[int, int]) -> int:
    return (run[0] + run[1]) // 2


def _bow_everywhere(line: np.ndarray, apexes: tuple[int, int], settings: JudgeSettings, seed: int) -> bool:
    """The bow read under every closure: the whole unknotted, the piece from the first end to the
    first bight's apex and the piece from the second's apex to the last end knotted."""
    first, last = apexes
    for closure in CLOSURES:
        kw = {"projections": settings.projections, "seed": seed, "closure": closure}
        if analyse(line, **kw).knot != "unknot":
            return False
        pieces = (line[: first + 1], line[last:][::-1])
        if any(len(piece) < 4 or analyse(piece, **kw).knot == "unknot" for piece in pieces):
            return False
    return True


def _knot_name(report: KnotReport, bights: int) -> str:
    if report.knot == "unknot" and bights:
        return "bow" if bights >= 2 else "slip"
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
    spacing = rope.params.spacing_m
    bowknot = spec.knot == "bowknot"
    # the rope as the robot hands it over, still held: an overhand must already read trefoil here and
    # a bow must already be slipped from both ends, so that no knot made by the judge's own release
    # or tug counts (docs/judge.md, "Made by the judge")
    held_line = rope.centreline()
    held = analyse(held_line, projections=settings.projections, seed=spec.seed)
    held_bights = _bights(_ends(held_line, settings, spec.seed), spacing, settings) if bowknot else []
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
    before_bights = _bights(_ends(before_line, settings, spec.seed), spacing, settings)

    if bowknot and len(before_bights) == 2:
        # a bow's two bights pulled apart tighten it (its tails pulled would untie it)
        links = (
            min(_apex(before_bights[0]), rope.params.links - 1),
            min(_apex(before_bights[1]), rope.params.links - 1),
        )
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
    after_ends = _ends(line, settings, spec.seed)
    after_bights = _bights(after_ends, spacing, settings)
    # a reading must not rest on where an open end lies: checked only for a knot that would count
    robust = (
        robust_knot(line, trim=settings.end_trim_points, projections=settings.projections, seed=spec.seed)
        if spec.knot == "overhand" and after.knot == "trefoil"
        else None
    )
    bow_read = bowknot and len(after_bights) == 2
    bow_everywhere = bow_read and _bow_everywhere(
        line, (_apex(after_bights[0]), _apex(after_bights[1])), settings, spec.seed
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
        end_artifact = bow_read and not bow_everywhere
        # freeing a turn from the fingers round a bight laid in their gap could make a slip knot
        made_by_judge = bow_everywhere and len(held_bights) < 2
        success = bow_everywhere and not made_by_judge
        if made_by_judge:
            reason = f"the judge made the bow (the held rope slipped from {len(held_bights)} end(s)): no bow was tied"
        elif end_artifact:
            reason = "the bow's reading rests on one closure of the open ends"
        elif success:
            reason = "bow held the tug (both ends slipped: two bights)"
        elif len(before_bights) == 2:
            reason = f"bow lost in the tug ({len(after_bights)} bight(s) left, whole rope {after.knot})"
        elif after_bights:
            reason = "slip knot with one bight (slipped from one end), a bow needs two"
        else:
            reason = f"no slip knot (whole rope determinant {after.determinant})"

    def reading(report: KnotReport, bights: list[tuple[int, int]]) -> dict:
        return {**report.to_dict(), "slip": bool(bights) and report.knot == "unknot", "bights": bights}

    return Result(
        trial_id=spec.trial_id,
        success=bool(success),
        knot_found="judge-made"
        if made_by_judge
        else "end-artifact"
        if end_artifact
        else _knot_name(after, len(after_bights)),
        reason=reason,
        sim_time_s=world.sim_time_s,
        invariants={
            "held": reading(held, held_bights) if bowknot else held.to_dict(),
            "before_tug": reading(before, before_bights),
            "after_tug": {
                **reading(after, after_bights),
                "slipped_ends": after_ends.to_dict(),
                "robust": robust.to_dict() if robust is not None else None,
                "bow_under_every_closure": bow_everywhere,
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
