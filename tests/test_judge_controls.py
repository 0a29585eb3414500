"""The judge in the real world: knots it must keep, and negative controls it must not be fooled by.

Each case lays the rope along a known curve in the full scene (robot, table, box) and runs the
world's own judge: hands open, rope-robot collision off, settle, tug, read the centreline.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from knotlab import robot as rb
from knotlab.messages import TrialSpec
from knotlab.sim.rope import prebuilt_curve
from knotlab.sim.scenario import SceneGeometry, initial_posture
from knotlab.sim.world import World


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def _place(points: np.ndarray, centre: np.ndarray, yaw_rad: float = 0.0) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return points @ rot.T + centre


FREE_AIR = np.array([0.66, 0.0, 0.93])  # in front of the hands, clear of the grippers and the box
SEEDS = range(5)  # rates over five placements: a chaotic outcome on one may differ on another machine


def _placed(kind: str, seed: int) -> np.ndarray:
    """A prebuilt curve in free air: seed 0 as in session 1 (turned a quarter about z); other
    seeds turned about z by up to a half turn and tilted up to 0.3 rad about x."""
    points = prebuilt_curve(kind).points
    if seed == 0:
        return _place(points, FREE_AIR, math.pi / 2)
    rng = np.random.default_rng(seed)
    tilt = float(rng.uniform(-0.3, 0.3))
    c, s = math.cos(tilt), math.sin(tilt)
    tilted = points @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]).T
    return _place(tilted, FREE_AIR, math.pi / 2 + float(rng.uniform(-math.pi / 2, math.pi / 2)))


def _judge(world: World, knot: str, curve: np.ndarray, seed: int = 0):
    world.reset(
        TrialSpec(f"control-{knot}", knot=knot, seed=seed, randomise=False), rope_polyline=curve, settle=False
    )
    return world.judge()


def test_pre_tied_overhand_keeps_its_knot_through_the_tug(world: World) -> None:
    """Kept (judged an overhand, no strand through another) in >= 4 of 5 placements."""
    kept = []
    for seed in SEEDS:
        result = _judge(world, "overhand", _placed("overhand", seed), seed)
        kept.append(
            result.success
            and result.knot_found == "overhand"
            and result.invariants["after_tug"]["determinant"] == 3
            and result.tug["max_penetration_m"] < 0.004
        )
    assert sum(kept) >= 4, kept


@pytest.mark.parametrize("kind", ["overhand-control", "loop", "straight"])
def test_unknotted_curves_are_not_knots(world: World, kind: str) -> None:
    """Judged no knot in >= 4 of 5 placements."""
    found = [_judge(world, "overhand", _placed(kind, seed), seed).knot_found for seed in SEEDS]
    assert sum(1 for f in found if f == "none") >= 4, found


@pytest.mark.parametrize("knot", ["overhand", "bowknot"])
def test_the_initial_state_draped_and_twisted_on_the_fingers_is_no_knot(world: World, knot: str) -> None:
    world.reset(TrialSpec(f"draped-{knot}", knot=knot, seed=5))
    result = world.judge()
    assert not result.success
    if knot == "overhand":
        assert result.knot_found == "none", result.reason
    else:
        # the bowknot's start as held is no slip knot (no bight); freed from the level left hand,
        # its turn may fall round the bight laid in its gap (one bight, a slip knot, session 14):
        # never a bow, which needs two bights already as the hands hold the rope
        assert not result.invariants["held"]["bights"], result.invariants["held"]
        assert result.knot_found in ("none", "slip"), result.reason


def _finger_axis_points(side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centre line of the outer finger of a hand at the initial posture: (base, direction, u, v)."""
    q = initial_posture(SceneGeometry())
    T = rb.fk(side, q[rb.arm_slice(side)], "tcp")
    tcp, approach, finger_axis = T[:3, 3], T[:3, 2], T[:3, 1]
    g = rb.GRIPPER
    offset = 0.5 * float(q[rb.gripper_index(side)]) + g.pad_thickness_m + 0.5 * g.finger_thickness_m
    centre = tcp + finger_axis * offset
    u = finger_axis
    v = np.cross(approach, u)
    return centre, approach, u, v


def _wound_curve(turns: float, radius_m: float = 0.017, through: bool = False) -> np.ndarray:
    """A rope wound ``turns`` times round the left hand's outer finger, tails hanging off both sides.

    With ``through`` the last end is passed back through the first turn's loop along the finger:
    a hitch that holds only while the finger is in it.
    """
    centre, axis, u, v = _finger_axis_points("left")
    t = np.linspace(0.0, 2 * math.pi * turns, int(200 * turns))
    pitch = 0.012 / (2 * math.pi)
    helix = (
        centre[None]
        + np.outer(np.cos(t), u) * radius_m
        + np.outer(np.sin(t), v) * radius_m
        + np.outer(t * pitch - 0.006 * turns, axis)
    )
    down = np.array([0.0, 0.0, -1.0])
    head = helix[0] + np.outer(np.linspace(0.55, 0.0, 120, endpoint=False), -v + 0.2 * down)
    if through:
        back = np.linspace(helix[-1], helix[0] - axis * 0.03, 40)
        tail_start = back[-1]
        tail = tail_start + np.outer(np.linspace(0.0, 0.6, 120)[1:], down)
        return np.concatenate([head, helix, back[1:], tail])
    tail = helix[-1] + np.outer(np.linspace(0.0, 0.6, 120)[1:], down + 0.2 * v)
    return np.concatenate([head, helix, tail])


def test_a_rope_wound_round_a_finger_is_no_knot(world: World) -> None:
    result = _judge(world, "overhand", _wound_curve(1.5))
    assert not result.success
    assert result.knot_found == "none", result.reason


def test_a_loop_held_open_by_a_finger_with_the_end_through_it_is_no_knot_once_the_finger_is_gone(
    world: World,
) -> None:
    result = _judge(world, "overhand", _wound_curve(1.0, through=True))
    assert not result.success
    assert result.knot_found == "none", result.reason


def test_slipped_overhand_is_a_slip_knot_not_an_overhand(world: World) -> None:
    """A slipped knot is no overhand (whole rope determinant 1) and reads as a slip knot once freed
    and settled: both in >= 4 of 5 placements. (The overhand tug then pulls its free end, which
    unties it, as it does a real one: 4 of 5 came undone, docs/rope.md 'Grip'.)"""
    results = [_judge(world, "overhand", _placed("slipped-overhand", seed), seed) for seed in SEEDS]
    not_overhand = [not r.success and r.invariants["before_tug"]["determinant"] == 1 for r in results]
    slip = [bool(r.invariants["before_tug"]["slip"]) for r in results]
    assert sum(not_overhand) >= 4, [r.reason for r in results]
    assert sum(slip) >= 4, slip


def _slipped_round_the_box(world: World) -> np.ndarray:
    """Geometry only: the overhand's settled crossed start with its end replaced by a bight whose
    apex is pushed 7 cm on through the left turn (toward the palm) and whose second leg comes back
    out past the fingertips and hangs: the slipped overhand, tied round the box, that passing a
    bight instead of the end through the turn would make."""
    q = world._servo
    frame = rb.fk("left", q[rb.arm_slice("left")], "tcp")
    approach, side = frame[:3, 2], frame[:3, 1]
    line = world.rope.centreline()
    end = line[-1]
    leg1 = np.array([end - approach * d for d in np.linspace(0.01, 0.07, 7)])
    leg2 = leg1[::-1] + side * 0.015
    out = np.array([end + side * 0.015 + approach * d for d in np.linspace(0.0, 0.06, 6)])
    hang = np.array([out[-1] - np.array([0.0, 0.0, d]) for d in np.linspace(0.02, 0.3, 8)])
    return np.vstack([line, leg1, leg2, out, hang])


def test_a_slipped_overhand_tied_round_the_box_is_a_slip_knot_not_a_bow(world: World) -> None:
    """A slipped overhand whose standing part runs round the box is slipped from one end only: a
    slip knot with one bight, no bow (sessions 1-10 counted the loop round the box as a bow's second
    loop). 3 of 3 on the reference machine, 2 asserted."""
    from knotlab.sim.judge import JudgeSettings, _bights, _ends

    settings, readings = JudgeSettings(), []
    for seed in (20000, 20001, 20002):
        world.reset(TrialSpec(f"slipped-box-{seed}", knot="overhand", pattern=1, seed=seed))
        line = _slipped_round_the_box(world)
        ends = _ends(line, settings, seed)
        readings.append((ends.whole.knot, len(_bights(ends, 0.02, settings))))
    assert sum(r == ("unknot", 1) for r in readings) >= 2, readings
