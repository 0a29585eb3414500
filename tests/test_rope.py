"""The rope model: build, curves, tug, integrity, determinism, and the knot core's grip.

Numbers behind the thresholds: docs/rope.md (scripts/rope_experiments.py).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pybullet as p
import pytest

from knotlab import topology
from knotlab.messages import TrialSpec
from knotlab.sim import rope_checks
from knotlab.sim.physics import PhysicsSettings, apply
from knotlab.sim.rope import (
    CURVE_KINDS,
    WHITE,
    Rope,
    RopeParams,
    dress_slipped_overhand,
    free_tail_links,
    hold,
    prebuilt_curve,
    resample_chain,
    tug,
)
from knotlab.sim.world import World

LIFT = np.array([0.0, 0.0, 1.0])


@pytest.fixture
def client() -> Iterator[int]:
    cid = p.connect(p.DIRECT)
    apply(cid, PhysicsSettings())
    yield cid
    p.disconnect(cid)


def rotated(points: np.ndarray, seed: int) -> np.ndarray:
    """The curve turned by a seeded random rotation (seed 0: as built) and lifted 1 m."""
    if seed == 0:
        return points + LIFT
    rng = np.random.default_rng(seed)
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    th = rng.uniform(0.0, 2.0 * np.pi)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    r = np.eye(3) + np.sin(th) * k + (1.0 - np.cos(th)) * k @ k
    return points @ r.T + LIFT


# ------------------------------------------------------------------------------- build and curves


def test_params_validate_and_white_rope() -> None:
    with pytest.raises(ValueError):
        RopeParams(links=2)
    with pytest.raises(ValueError):
        RopeParams(friction=-0.1)
    with pytest.raises(ValueError):
        RopeParams(rgba_first_half=(1.0, 0.0, 0.0))  # type: ignore[arg-type]
    white = RopeParams.white(links=40)
    assert white.rgba_first_half == white.rgba_second_half == WHITE
    assert white.links == 40
    assert RopeParams().rgba_first_half != RopeParams().rgba_second_half  # red/blue changes colour


def test_rope_follows_given_centreline(client: int) -> None:
    params = RopeParams(links=30)
    rope = Rope(client, params, prebuilt_curve("straight").points + LIFT)
    line = rope.centreline()
    assert line.shape == (31, 3)
    assert rope.link_positions().shape == (30, 3)
    assert len(rope.body_ids) == 30
    assert np.allclose(np.linalg.norm(np.diff(line, axis=0), axis=1), params.spacing_m, atol=1e-6)
    assert np.allclose(line[0], [-0.6, 0.0, 1.0], atol=1e-9)
    assert rope.max_joint_gap_m() < 1e-6
    # (links + 1, 3) joint points already spaced by the link length are used as they are
    joints = resample_chain(prebuilt_curve("overhand").points, 30, params.spacing_m) + LIFT
    again = Rope(client, params, joints)
    assert np.allclose(again.centreline(), joints, atol=1e-6)
    with pytest.raises(ValueError):
        Rope(client, params, np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]))  # too short


@pytest.mark.parametrize("links", [60, 80])
def test_prebuilt_curves_are_the_knots_they_say_and_clear_of_themselves(links: int) -> None:
    expected = {  # kind: (whole-rope determinant, is a slip knot)
        "straight": (1, False),
        "hanging": (1, False),
        "draped": (1, False),
        "loop": (1, False),
        "overhand": (3, False),
        "overhand-control": (1, False),
        "slipped-overhand": (1, True),
        "slipped-control": (1, False),
    }
    assert set(expected) == set(CURVE_KINDS)
    params = RopeParams(links=links)
    for kind, (det, slip) in expected.items():
        joints = resample_chain(prebuilt_curve(kind).points, links, params.spacing_m)
        assert topology.analyse(joints).determinant == det, kind
        assert topology.slip_knot_test(joints).is_slip == slip, kind
        # no two non-neighbouring links closer than a diameter: the rope starts without overlaps
        s = np.linspace(0.0, 1.0, 7)
        pts = joints[:-1, None] * (1 - s)[None, :, None] + joints[1:, None] * s[None, :, None]
        flat = pts.reshape(-1, 3)
        d = np.linalg.norm(flat[:, None] - flat[None], axis=2)
        link = np.repeat(np.arange(links), len(s))
        d[np.abs(link[:, None] - link[None]) < 2] = np.inf
        assert d.min() > params.diameter_m, (kind, d.min())


def test_set_collision_with_and_remove(client: int) -> None:
    shelf = p.createMultiBody(
        0,
        p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.8, 0.2, 0.01], physicsClientId=client),
        basePosition=[0, 0, 0.98],
        physicsClientId=client,
    )
    rope = Rope(client, RopeParams(links=30), prebuilt_curve("straight").points + LIFT)
    for _ in range(120):
        rope.before_step()
        p.stepSimulation(physicsClientId=client)
    assert rope.link_positions()[:, 2].min() > 0.98  # lies on the shelf
    rope.set_collision_with(shelf, False)
    for _ in range(120):
        rope.before_step()
        p.stepSimulation(physicsClientId=client)
    assert rope.link_positions()[:, 2].max() < 0.95  # fell through it
    n_bodies = p.getNumBodies(physicsClientId=client)
    rope.remove()
    assert p.getNumBodies(physicsClientId=client) == n_bodies - 30
    assert rope.body_ids == []


# ------------------------------------------------------------------------------ tug and integrity


def test_pretied_overhand_keeps_determinant_3_through_the_tug(client: int) -> None:
    """Ends pulled apart at 10 N (1000 m/s^2 per 10 g link), 0.3 m/s for 1.5 s, held 1 s: still a
    trefoil, no strand through another, rope taken up, in >= 4 of 5 seeded orientations."""
    kept = []
    for seed in range(5):
        p.resetSimulation(physicsClientId=client)
        apply(client, PhysicsSettings())
        rope = Rope(client, RopeParams(), rotated(prebuilt_curve("overhand").points, seed))
        report = tug(client, rope, 10.0, 0.3, 1.5, hold_s=1.0, sample_every=2)
        knot = topology.analyse(rope.centreline())
        assert report.pulled_links == (0, rope.params.links - 1)
        # no strand through another: contacts never deeper than 80% of a diameter (measured: 2.1 mm)
        kept.append(
            knot.knot == "trefoil"
            and report.max_penetration_m < 0.8 * rope.params.diameter_m
            and report.slack_m > 0.0  # the knot takes up rope
        )
    assert sum(kept) >= 4, kept


def test_integrity_no_joint_gap_above_a_tenth_of_a_segment_in_a_20_s_hold(client: int) -> None:
    rope = Rope(client, RopeParams(), prebuilt_curve("hanging").points + LIFT)
    hold(client, rope, 0)
    hold(client, rope, -1)
    steps = int(round(20.0 / PhysicsSettings().time_step_s))
    worst = 0.0
    for _ in range(steps):
        rope.before_step()
        p.stepSimulation(physicsClientId=client)
        worst = max(worst, rope.max_joint_gap_m())
    assert worst < 0.1 * rope.spacing_m, worst  # measured: 1.05 mm of 15 mm
    assert rope.centreline()[:, 2].min() > 0.5  # still hanging from its ends


def test_same_build_and_steps_give_bit_identical_centrelines() -> None:
    lines = []
    for _ in range(2):
        cid = p.connect(p.DIRECT)
        apply(cid, PhysicsSettings())
        rope = Rope(cid, RopeParams(), rotated(prebuilt_curve("overhand").points, 3))
        tug(cid, rope, 10.0, 0.3, 0.5, hold_s=0.2)
        lines.append(rope.centreline())
        p.disconnect(cid)
    assert lines[0].tobytes() == lines[1].tobytes()


# --------------------------------------------------------------------------------- a cord, not a chain
# docs/rope.md "Cord behaviour" (scripts/cord_behaviour.py prints the same rows per seed). Each
# behaviour over five seeds (0: as laid; others: the laid curve perturbed by about a millimetre),
# asserting a rate with a margin: a chaotic outcome on one seed may differ on another machine.

BEHAVIOUR_SEEDS = range(5)


def seeds_meeting(check, accept) -> int:
    return sum(bool(accept(check(seed=seed))) for seed in BEHAVIOUR_SEEDS)


def test_a_clamped_10_cm_end_stands_out_like_a_cord() -> None:
    """Droop <= 3 cm in every seed (measured 0.2-0.3 cm; the old torque model 7.6-9.4 cm)."""
    assert seeds_meeting(rope_checks.cantilever, lambda r: r.droop_m <= 0.03) == 5


def test_a_clamped_end_is_at_rest() -> None:
    """The tip's path over the last 0.5 s of 2 s <= 1 cm (measured 0.00 cm; old model 22-44 cm)."""
    assert seeds_meeting(rope_checks.cantilever, lambda r: r.tip_path_m <= 0.01) >= 4


def test_a_pushed_tail_settles() -> None:
    """A 30 cm tail from a clamp, its end pushed 3 cm and let go: the end's largest distance from
    its mean over 1.5-2.0 s after release <= 1 cm (measured 0.72-0.81 cm)."""
    assert seeds_meeting(rope_checks.tail_settle, lambda r: r.spread_m <= 0.01 and r.pushed_m > 0.025) >= 4


def test_damping_is_not_honey() -> None:
    """A straight 40 cm rope dropped from rest falls 1 m in <= 0.5 s (free fall: 0.45 s)."""
    assert seeds_meeting(rope_checks.free_fall, lambda r: r.fall_time_s <= 0.5) >= 4


def test_a_released_coil_stays() -> None:
    """One 3 cm turn with 20 cm ends laid on a table and let go: each end travels <= 5 cm in 3 s
    (measured 1.0-2.0 cm; the old model unwinds, 172-174 cm)."""
    assert seeds_meeting(rope_checks.released_coil, lambda r: r.end_path_m <= 0.05) >= 4


def test_a_pinched_loop_stays_open() -> None:
    """A 40 cm crossed loop pinched at its crossing, hanging 1 s: the widest horizontal extent of
    the loop's links >= 8 cm (measured 11.5-12.0 cm of 11.8 laid; the old model 5.4-6.4 cm)."""
    assert seeds_meeting(rope_checks.pinched_loop, lambda r: r.width_m >= 0.08) >= 4


def test_the_old_torque_model_fails_the_cord_checks() -> None:
    """Control: the checks above can fail; sessions 1-3's rope droops and unwinds."""
    old = replace(RopeParams(), bending="torque", links=80)
    one_pass = PhysicsSettings(non_contact_inner_iterations=1)
    assert rope_checks.cantilever(old, one_pass).droop_m > 0.05
    assert rope_checks.released_coil(old, one_pass).end_path_m > 0.5


# ------------------------------------------------------------------------------------------ grip

GRIP_SEEDS = range(5)
GRIP_LOOP_PULL_N = 5.0  # the pull on the bight's loop while the standing end is held
GRIP_TAIL_PULL_N = 10.0  # the pull on the free tail while the standing end is held (an untie)
GRIP_MAX_DRAWN_LINKS = 3  # a held bight may draw its free tail in by at most this (6 cm)


def dressed_slipped_overhand(cid: int, seed: int, params: RopeParams | None = None) -> tuple[Rope, int]:
    """A pre-tied slipped overhand, dressed as one dresses a bow (standing end A held, the bight's
    apex pulled away at 10 N), then gravity off: the 0.6 kg rope's own weight would hang on its free
    tail and hold the bight in, a load a real cord's tail never puts on its knot."""
    params = params or RopeParams()
    curve = prebuilt_curve("slipped-overhand")
    rope = Rope(cid, params, rotated(curve.points, seed))
    apex = curve.link_index("apex", params.links)
    dress_slipped_overhand(cid, rope, apex, 10.0)
    assert topology.slip_knot_test(rope.centreline(), apex_index=apex).is_slip
    p.setGravity(0, 0, 0, physicsClientId=cid)
    return rope, apex


def _fresh_dressed(cid: int, seed: int, params: RopeParams | None) -> tuple[Rope, int]:
    p.resetSimulation(physicsClientId=cid)
    apply(cid, PhysicsSettings())
    return dressed_slipped_overhand(cid, seed, params)


def loop_pull_keeps_the_bight(cid: int, seed: int, params: RopeParams | None = None) -> bool:
    """Standing end A held, the bight's loop pulled away at 5 N (as one pulls a bow's loops): True
    when the rope is still a slip knot and its free tail was not drawn into the knot."""
    rope, apex = _fresh_dressed(cid, seed, params)
    tail = free_tail_links(rope)
    tug(cid, rope, GRIP_LOOP_PULL_N, 0.2, 0.6, hold_s=0.6, links=(0, apex), anchor_first=True)
    drawn = tail - free_tail_links(rope)
    return (
        topology.slip_knot_test(rope.centreline(), apex_index=apex).is_slip and drawn <= GRIP_MAX_DRAWN_LINKS
    )


def tail_pull_keeps_the_bight(cid: int, seed: int, params: RopeParams | None = None) -> bool:
    """Standing end A held, the free tail pulled at 10 N, 0.3 m/s for 1 s (how a bow is untied):
    True when the bight is still through the loop (still a slip knot)."""
    rope, apex = _fresh_dressed(cid, seed, params)
    tug(
        cid,
        rope,
        GRIP_TAIL_PULL_N,
        0.3,
        1.0,
        hold_s=0.3,
        links=(0, -1),
        anchor_first=True,
        sample_every=10**9,
    )
    after = topology.slip_knot_test(rope.centreline())
    return not (after.whole.knot == "unknot" and after.cut.knot == "unknot")


def test_tightened_slipped_overhand_keeps_its_bight_when_its_loop_is_pulled(client: int) -> None:
    """The grip a bow needs: its loops pulled against the standing part tighten it; the free tail is
    not drawn through (docs/rope.md, 'Grip': 5 of 5 seeds; also held 12 N in 4 of 5)."""
    assert sum(loop_pull_keeps_the_bight(client, seed) for seed in GRIP_SEEDS) >= 4


def test_friction_grips_the_bight_against_a_pull_on_its_tail(client: int) -> None:
    """Friction is what holds the bight when its tail is pulled: with the standing end held and the
    tail pulled at 10 N the model keeps its bight in clearly more seeds than the same rope without
    friction between strands, which lets it slide out (the grip is friction, not glue; measured
    docs/rope.md 'Grip'). Session 3's version pulled the tail with the standing end free: a stiff
    rope is then drawn along as a whole and no bight comes out, whatever the friction."""
    model = sum(tail_pull_keeps_the_bight(client, seed) for seed in GRIP_SEEDS)
    slippery = replace(RopeParams(), friction=0.0)
    control = sum(tail_pull_keeps_the_bight(client, seed, slippery) for seed in GRIP_SEEDS)
    assert model >= control + 2, (model, control)


def test_rope_params_are_free(client: int) -> None:
    """Any colour and physical parameters can be given, and reach pybullet."""
    params = replace(
        RopeParams(),
        links=20,
        length_m=0.6,
        diameter_m=0.008,
        mass_per_link_kg=0.02,
        friction=0.3,
        linear_damping=0.1,
        angular_damping=0.2,
        bend_stiffness_nm_per_rad=0.05,
        rgba_first_half=(0.1, 0.9, 0.1, 1.0),
        rgba_second_half=(0.9, 0.9, 0.1, 1.0),
    )
    rope = Rope(client, params, prebuilt_curve("straight", length_m=0.6).points + LIFT)
    info = p.getDynamicsInfo(rope.body_ids[0], -1, physicsClientId=client)
    assert info[0] == pytest.approx(0.02)
    assert info[1] == pytest.approx(0.3)
    assert np.allclose(np.linalg.norm(np.diff(rope.centreline(), axis=0), axis=1), 0.03, atol=1e-6)
    colours = [
        p.getVisualShapeData(b, physicsClientId=client)[0][7] for b in (rope.body_ids[0], rope.body_ids[-1])
    ]
    assert np.allclose(colours[0], (0.1, 0.9, 0.1, 1.0)) and np.allclose(colours[1], (0.9, 0.9, 0.1, 1.0))


def test_physics_settings_take_named_overrides_and_refuse_bad_ones() -> None:
    s = PhysicsSettings().overridden(["cone_friction=false", "constraint_erp=0.2", "substeps=2"])
    assert (s.cone_friction, s.constraint_erp, s.substeps) == (False, 0.2, 2)
    for bad, named in (
        ("bogus=1", "bogus"),
        ("cone_friction=maybe", "cone_friction"),
        ("substeps=x", "substeps"),
    ):
        with pytest.raises(ValueError, match=named):
            PhysicsSettings().overridden([bad])
    with pytest.raises(ValueError, match="constraint_erp"):
        PhysicsSettings().overridden(["constraint_erp=2"])  # out of range: __post_init__ still checks
    with pytest.raises(ValueError, match="contact_breaking_threshold_m"):
        PhysicsSettings(contact_breaking_threshold_m=0.0)


# ------------------------------------------------------------------------------- the scene's start

START_CONDITIONS = (("overhand", 1), ("overhand", 2), ("overhand", 3), ("bowknot", None))


def test_the_scene_starts_with_the_rope_on_both_hands() -> None:
    """The scenario's initial state for every knot and pattern (2 seeds each, 8 in all), held still
    for 2 s after its settling: the rope still touches both hands in >= 7 of 8. (20 seeds took
    3.5 min of the suite; `scripts/world_pictures.py` shows the starts themselves.)"""
    world = World()
    try:
        kept = []
        for seed in range(8):
            knot, pattern = START_CONDITIONS[seed % 4]
            world.reset(TrialSpec(f"start-{seed}", knot=knot, pattern=pattern, seed=seed))
            for _ in range(int(round(2.0 / world.dt_s))):
                world.hold_step()
            left, right = world._rope_contacts("left"), world._rope_contacts("right")
            kept.append(bool(left[0] | left[1]) and bool(right[0] | right[1]))
    finally:
        world.close()
    assert sum(kept) >= 7, kept
