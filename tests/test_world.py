"""The world's contract: determinism, sensors that mean what they say, scenarios, grasping, safety."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from knotlab import robot as rb
from knotlab.messages import IMAGE_SHAPE, Command, SpecError, TrialSpec
from knotlab.sim.sensors import proximity_value
from knotlab.sim.world import World


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def _run(world: World, spec: TrialSpec, steps: int) -> list:
    obs = world.reset(spec)
    out = [obs]
    for _ in range(steps):
        targets = obs.joints.copy()
        targets[rb.RIGHT_ARM] += 0.05  # both arms moving, the rope disturbed
        obs = world.step(Command(spec.trial_id, obs.step, targets))
        out.append(obs)
    return out


def test_same_spec_and_seed_give_bit_identical_observations(world: World) -> None:
    spec = TrialSpec("det", knot="overhand", pattern=2, seed=11)
    a = _run(world, spec, 4)
    b = _run(world, spec, 4)
    for x, y in zip(a, b, strict=True):
        assert x.image.tobytes() == y.image.tobytes()
        assert x.joints.tobytes() == y.joints.tobytes()
        assert x.proximity == y.proximity
    other = _run(world, TrialSpec("det", knot="overhand", pattern=2, seed=12), 0)
    assert other[0].image.tobytes() != a[0].image.tobytes()  # and the seed does change the scene


def test_observation_shapes_and_joint_order(world: World) -> None:
    obs = world.reset(TrialSpec("shape", knot="bowknot", seed=1))
    assert obs.image.shape == IMAGE_SHAPE and obs.image.dtype == np.uint8
    assert obs.joints.shape == (14,)
    assert np.allclose(
        obs.joints[[rb.LEFT_GRIPPER, rb.RIGHT_GRIPPER]], world.config.scene.initial_opening_m, atol=2e-3
    )
    assert [e.name for e in world.drain_events()] == ["initial"]


def test_rope_stays_whole_and_on_the_fingers_while_the_robot_holds_still(world: World) -> None:
    world.reset(TrialSpec("hold", knot="overhand", pattern=1, seed=2))
    worst = 0.0
    for _ in range(int(5.0 / world.dt_s)):
        world.hold_step()
        worst = max(worst, world.rope.max_joint_gap_m())
    # hung round the fingers and tied to the box under its 7.8 N weight, its joints open up to 10.0%
    # of a segment on this seed (docs/world.md; the rope's own 20 s hold: tests/test_rope.py)
    assert worst < 0.11 * world.rope.spacing_m
    left_a, left_b = world._rope_contacts("left")
    right_a, right_b = world._rope_contacts("right")
    assert (left_a | left_b) and (right_a | right_b), "the rope slid off a hand while nothing moved"


def test_proximity_reads_zero_beyond_10mm_and_rises_towards_contact(world: World) -> None:
    assert proximity_value(None) == 0.0 and proximity_value(0.012) == 0.0
    assert proximity_value(0.0) == 1.0 and proximity_value(0.005) == pytest.approx(0.5)
    world.reset(TrialSpec("prox", knot="overhand", seed=0, randomise=False))
    assert world.proximity.read() == 0.0  # nothing in front of the right fingertip at the start
    start, end = world.proximity.ray()
    axis = (end - start) / np.linalg.norm(end - start)
    link = world.rope.body_ids[40]
    readings = {}
    for d in (0.020, 0.012, 0.007, 0.003):
        # a rope link held across the ray, d + its radius from the ray's start
        pos = start + axis * (d + world.rope.params.radius_m)
        orn = p.getQuaternionFromEuler([np.pi / 2, 0, 0])
        p.resetBasePositionAndOrientation(link, pos.tolist(), orn, physicsClientId=world.client)
        p.performCollisionDetection(physicsClientId=world.client)
        readings[d] = world.proximity.read()
    assert readings[0.020] == 0.0 and readings[0.012] == 0.0
    assert 0.0 < readings[0.007] < readings[0.003] <= 1.0
    assert readings[0.007] == pytest.approx(proximity_value(0.007), abs=0.05)


def test_red_blue_and_white_ropes_look_different_to_the_camera(world: World) -> None:
    red_blue = world.reset(TrialSpec("c1", knot="overhand", rope="red-blue", seed=4)).image.astype(int)
    white = world.reset(TrialSpec("c2", knot="overhand", rope="white", seed=4)).image.astype(int)
    differ = np.abs(red_blue - white).sum(axis=2) > 90
    assert differ.sum() > 40  # rope pixels, not noise
    r, g, b = (red_blue[..., i] for i in range(3))
    assert ((r > g + 60) & (r > b + 60)).sum() > 10 and ((b > r + 60) & (b > g + 30)).sum() > 10
    wr, wg, wb = (white[..., i] for i in range(3))
    assert ((wr > wg + 60) & (wr > wb + 60)).sum() == 0  # no red in the white rope's picture


def test_bowknot_and_overhand_initial_states_differ_in_the_camera(world: World) -> None:
    over = world.reset(TrialSpec("v1", knot="overhand", seed=4, randomise=False)).image.astype(int)
    bow = world.reset(TrialSpec("v2", knot="bowknot", seed=4, randomise=False)).image.astype(int)
    assert (np.abs(over - bow).sum(axis=2) > 90).sum() > 30


def test_bad_specs_are_refused_with_the_field_named(world: World) -> None:
    with pytest.raises(SpecError, match="pattern"):
        world.reset(TrialSpec("bad", knot="bowknot", pattern=1))
    with pytest.raises(ValueError, match="rope_params"):
        world.reset(TrialSpec("bad", rope_params={"stiffnes": 1.0}))
    with pytest.raises(ValueError, match="friction"):
        world.reset(TrialSpec("bad", rope_params={"friction": "lots"}))
    with pytest.raises(ValueError, match="bending"):
        world.reset(TrialSpec("bad", rope_params={"bending": "elastic"}))
    # the overhand's crossed start lays the end in the left gap: a rope longer than its path is refused
    with pytest.raises(ValueError, match="rope_params"):
        world.reset(TrialSpec("bad", knot="overhand", rope_params={"length_m": 3.0}))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_overhand_starts_crossed_the_right_holding_the_left_with_the_end(world: World, seed: int) -> None:
    """The crossed start after settling: the right holds the rope, the left has the handed-over end
    between its pads (one of its last three links), short of the left turn (docs/world.md)."""
    world.reset(TrialSpec(f"cross-{seed}", knot="overhand", pattern=1, seed=seed))
    left, right = world.privileged_state().grasped_link
    n = len(world.rope.body_ids)
    assert n - 4 < left <= n - 1, (left, n)
    assert 0 <= right < n - 10, (right, n)
    # the end lies along the left fingers between the turn (<= 14 mm + the rope's radius) and the tips
    q = world._servo
    T = rb.fk("left", q[rb.arm_slice("left")], "tcp")
    g = rb.GRIPPER
    palm = T[:3, 3] - T[:3, 2] * (g.finger_length_m - 0.5 * g.pad_length_m)
    along = float((world.rope.centreline()[-1] - palm) @ T[:3, 2])
    assert 0.017 < along < g.finger_length_m, along


def _knot_with_the_end_pushed_through_the_left_turn(world: World) -> str:
    """Geometry only: the rope as it lies, its end carried on 7 cm toward the left palm (through the
    turn round the fingers), read as a knot: what the withdrawal makes of this start."""
    from knotlab.topology import analyse

    q = world._servo
    approach = rb.fk("left", q[rb.arm_slice("left")], "tcp")[:3, 2]
    c = world.rope.centreline()
    pushed = np.array([c[-1] - approach * d for d in np.linspace(0.01, 0.07, 6)])
    return analyse(np.vstack([c, pushed]), projections=7).knot


# development seeds on which the turn, laid with a 6 mm pitch (sessions 5-7), settled inverted
INVERTED_AT_6MM = (20045, 20050, 20061, 20104, 20106, 20129)


def test_the_left_turn_settles_with_the_handedness_that_ties_the_overhand(world: World) -> None:
    """The pattern-1 turn is a helix round the left fingers; laid with a 6 mm pitch it settled
    inverted on these seeds (the end pushed through it then gave an unknot); with the scenario's
    pitch the end pushed through it gives a trefoil (docs/motions.md, "Session 8"). 6 of 6 on the
    reference machine; 4 asserted, a margin for other machines' physics."""
    readings = {}
    for seed in INVERTED_AT_6MM:
        world.reset(TrialSpec(f"turn-{seed}", knot="overhand", pattern=1, seed=seed))
        readings[seed] = _knot_with_the_end_pushed_through_the_left_turn(world)
    assert sum(k == "trefoil" for k in readings.values()) >= 4, readings


# development seeds on which pattern 3's tip turn, laid with a 10 mm pitch (sessions 8-9), read no
# trefoil after the withdrawal, nor with its end pushed through it (unknot on all 4)
TIP_TURN_LOST_AT_10MM = (20104, 20106, 20129, 20143)


def test_the_tip_turn_of_pattern_3_settles_with_the_handedness_that_ties_the_overhand(world: World) -> None:
    """Pattern 3's turn lies near the fingertips; with its 14 mm pitch (`hook_tip_advance_m`) the
    end pushed through it gives a trefoil on the seeds where 10 mm gave none (docs/motions.md,
    "Session 10"). 4 of 4 on the reference machine; 3 asserted, a margin for other machines."""
    readings = {}
    for seed in TIP_TURN_LOST_AT_10MM:
        world.reset(TrialSpec(f"tip-{seed}", knot="overhand", pattern=3, seed=seed))
        readings[seed] = _knot_with_the_end_pushed_through_the_left_turn(world)
    assert sum(k == "trefoil" for k in readings.values()) >= 3, readings


def test_the_end_pushed_through_a_turn_wound_the_other_way_is_no_knot() -> None:
    """The control of the test above: the same reading with the turn wound the other way round the
    fingers (sessions 1-4's winding) is an unknot, so the reading sees the turn's handedness."""
    from dataclasses import replace

    from knotlab.sim.scenario import SceneGeometry
    from knotlab.sim.world import WorldConfig

    w = World(WorldConfig(scene=replace(SceneGeometry(), overhand_left_turn_mirrored=False)))
    try:
        w.reset(TrialSpec("turn-other", knot="overhand", pattern=1, seed=INVERTED_AT_6MM[0]))
        assert _knot_with_the_end_pushed_through_the_left_turn(w) != "trefoil"
    finally:
        w.close()


def test_safety_layer_clips_limits_and_limits_the_jump(world: World) -> None:
    obs = world.reset(TrialSpec("safe", knot="overhand", seed=0, randomise=False))
    wild = obs.joints.copy()
    wild[0] += 3.0  # far more than 180 deg/s allows in one 0.2 s step
    wild[rb.LEFT_GRIPPER] = 0.5  # beyond the stroke
    before = world.target.copy()  # the jump is limited from the last target (the joints lag it a little)
    world.step(Command("safe", obs.step, wild))
    assert abs(world.target[0] - before[0]) <= rb.JOINT_MAX_SPEED[0] * 0.2 + 1e-6
    assert world.target[rb.LEFT_GRIPPER] <= rb.GRIPPER.max_opening_m
    names = [e.name for e in world.drain_events()]
    assert "target_jump_limited" in names
    world.step(Command("safe", 1, np.full(14, np.nan)))
    assert "bad_command" in [e.name for e in world.drain_events()]


def _rope_through_left_pads(world: World) -> np.ndarray:
    """A rope hanging straight down between the left hand's open pads, then along the table."""
    tcp = rb.fk("left", world.target[rb.LEFT_ARM], "tcp")[:3, 3]
    top = tcp + np.array([0.0, 0.0, 0.2])
    floor = world.config.scene.table_top_z_m + 0.004
    return np.array([top, [tcp[0], tcp[1], floor], [0.75, tcp[1], floor], [0.75, -0.5, floor]])


def _close_left(world: World, opening_m: float, steps: int) -> None:
    q = world.target.copy()
    for _ in range(steps):
        q[rb.LEFT_GRIPPER] = opening_m
        world.step(Command(world.spec.trial_id, world.step_count, q))


def test_closing_on_the_rope_grasps_it_opening_releases_it_and_a_hard_pull_slips(world: World) -> None:
    spec = TrialSpec("grasp", knot="overhand", seed=0, randomise=False)
    world.reset(spec, settle=False)
    world.reset(spec, rope_polyline=_rope_through_left_pads(world), settle=False)
    _close_left(world, 0.0, 4)
    events = [(e.name, e.detail.get("side")) for e in world.drain_events()]
    assert ("made", "left") in events
    held = world.privileged_state().grasped_link[0]
    assert held >= 0
    assert ("made", "right") not in events  # the other hand holds nothing
    _close_left(world, rb.GRIPPER.max_opening_m, 2)
    assert ("released", "left") in [(e.name, e.detail.get("side")) for e in world.drain_events()]
    assert world.privileged_state().grasped_link[0] == -1

    # grasp again, then pull the rope below the hand far harder than the grip's force limit
    world.reset(spec, rope_polyline=_rope_through_left_pads(world), settle=False)
    _close_left(world, 0.0, 4)
    world.drain_events()
    held = world.privileged_state().grasped_link[0]
    below = world.rope.body_ids[min(held + 3, len(world.rope.body_ids) - 1)]
    for _ in range(240):
        p.applyExternalForce(
            below, -1, [0.0, 0.0, -60.0], [0, 0, 0], p.LINK_FRAME, physicsClientId=world.client
        )
        world.hold_step()
        world._update_grasps()
        if world.privileged_state().grasped_link[0] == -1:
            break
    assert ("lost", "left") in [(e.name, e.detail.get("side")) for e in world.drain_events()]


def test_any_colour_and_physical_parameters_can_be_given(world: World) -> None:
    spec = TrialSpec(
        "custom",
        rope="custom",
        rope_rgb=[0.1, 0.8, 0.1],
        rope_params={"links": 60, "friction": 0.5, "spinning_friction": 0.001},
        seed=1,
        randomise=False,
    )
    obs = world.reset(spec)
    assert len(world.rope.body_ids) == 60 and world.rope.params.friction == 0.5
    spinning = p.getDynamicsInfo(world.rope.body_ids[0], -1, physicsClientId=world.client)[7]
    assert spinning == pytest.approx(0.001)
    r, g, b = (obs.image[..., i].astype(int) for i in range(3))
    assert ((g > r + 60) & (g > b + 60)).sum() > 10  # a green rope in the picture


def test_a_long_rope_starts_with_its_tails_on_the_table_not_inside_it(world: World) -> None:
    # a tail longer than the drop from the hand lies on the table top (the bowknot's start since
    # session 11: each tail 0.6 m from the other hand's fingers, the hands 0.32 m above the table);
    # a longer rope given in the spec lengthens both tails, and the cord's link length stays
    for rope_params, links in (({}, None), ({"length_m": 3.4}, 170)):
        world.reset(TrialSpec("long", knot="bowknot", rope_params=rope_params, randomise=False), settle=False)
        if links is not None:
            assert world.rope.params.links == links
        assert world.rope.spacing_m == pytest.approx(0.02)
        pts = world.rope.link_positions()
        top = world.config.scene.table_top_z_m
        assert pts[:, 2].min() > top, "a rope link was laid inside the table"
        on_table = pts[:, 2] < top + 0.01
        assert on_table[:5].all() and on_table[-5:].all()  # both ends lie on the table
