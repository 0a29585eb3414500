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
from knotlab.sim.physics import PhysicsSettings, apply
from knotlab.sim.rope import (
    CURVE_KINDS,
    WHITE,
    Rope,
    RopeParams,
    drag,
    dress_slipped_overhand,
    free_tail_links,
    hold,
    prebuilt_curve,
    resample_chain,
    tug,
)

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


@pytest.mark.parametrize("seed", [0, 1])
def test_pretied_overhand_keeps_determinant_3_through_the_tug(client: int, seed: int) -> None:
    """Ends pulled apart at 10 N (1000 m/s^2 per 10 g link), 0.3 m/s for 1.5 s, held 1 s."""
    rope = Rope(client, RopeParams(), rotated(prebuilt_curve("overhand").points, seed))
    report = tug(client, rope, 10.0, 0.3, 1.5, hold_s=1.0, sample_every=1)
    knot = topology.analyse(rope.centreline())
    assert knot.determinant == 3
    assert knot.knot == "trefoil"
    # no strand through another: contacts never deeper than 80% of a diameter (measured: 2.1 mm)
    assert report.max_penetration_m < 0.8 * rope.params.diameter_m
    assert report.slack_m > 0.0  # the knot takes up rope
    assert report.pulled_links == (0, rope.params.links - 1)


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


# ------------------------------------------------------------------------------------------ grip

GRIP_SEEDS = (0, 1, 2)
GRIP_LOOP_PULL_N = 5.0  # the pull on the bight's loop while the standing end is held
GRIP_MAX_DRAWN_LINKS = 3  # a held bight may draw its free tail in by at most this (4.5 cm)


def dressed_slipped_overhand(cid: int, seed: int, params: RopeParams | None = None) -> tuple[Rope, int]:
    """A pre-tied slipped overhand, dressed as one dresses a bow (standing end A held, the bight's
    apex pulled away at 10 N), then gravity off: the 0.8 kg rope's own weight would hang on its free
    tail and hold the bight in, a load a real cord's tail never puts on its knot."""
    params = params or RopeParams()
    curve = prebuilt_curve("slipped-overhand")
    rope = Rope(cid, params, rotated(curve.points, seed))
    apex = curve.link_index("apex", params.links)
    dress_slipped_overhand(cid, rope, apex, 10.0)
    assert topology.slip_knot_test(rope.centreline(), apex_index=apex).is_slip
    p.setGravity(0, 0, 0, physicsClientId=cid)
    return rope, apex


def loop_pull_keeps_the_bight(cid: int, seed: int, params: RopeParams | None = None) -> bool:
    """Standing end A held, the bight's loop pulled away at 5 N (as one pulls a bow's loops): True
    when the rope is still a slip knot and its free tail was not drawn into the knot."""
    p.resetSimulation(physicsClientId=cid)
    apply(cid, PhysicsSettings())
    rope, apex = dressed_slipped_overhand(cid, seed, params)
    tail = free_tail_links(rope)
    tug(cid, rope, GRIP_LOOP_PULL_N, 0.2, 0.6, hold_s=0.6, links=(0, apex), anchor_first=True)
    drawn = tail - free_tail_links(rope)
    return (
        topology.slip_knot_test(rope.centreline(), apex_index=apex).is_slip and drawn <= GRIP_MAX_DRAWN_LINKS
    )


def test_tightened_slipped_overhand_keeps_its_bight_when_its_loop_is_pulled(client: int) -> None:
    """The grip a bow needs: its loops pulled against the standing part tighten it; the free tail is
    not drawn through (docs/rope.md, 'Grip': held 5 N and more in every seed that dressed)."""
    for seed in GRIP_SEEDS:
        assert loop_pull_keeps_the_bight(client, seed), seed


def test_a_frictionless_rope_lets_the_pulled_bight_slide(client: int) -> None:
    """Control for the test above: without friction between strands the same pull draws the tail
    into the knot in at least one of the same seeds, so that test measures grip and not only the
    knot's shape (the chain's link bumps still catch in some seeds: docs/rope.md)."""
    slippery = replace(RopeParams(), friction=0.0)
    assert not all(loop_pull_keeps_the_bight(client, seed, slippery) for seed in GRIP_SEEDS)


def test_slipped_overhand_lets_its_bight_go_when_the_free_end_is_pulled(client: int) -> None:
    """With nothing holding the standing end (zero gravity, so its weight does not load the core),
    a pull on the free end draws the bight out: the grip comes from tension, not from glue."""
    for seed in GRIP_SEEDS:
        p.resetSimulation(physicsClientId=client)
        apply(client, PhysicsSettings())
        rope, _ = dressed_slipped_overhand(client, seed)
        line = rope.centreline()
        drag(client, rope, -1, line[-1] - line[0], 5.0, 0.3, 1.0, hold_s=0.2)
        after = topology.slip_knot_test(rope.centreline())
        assert after.whole.knot == "unknot" and after.cut.knot == "unknot", seed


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
