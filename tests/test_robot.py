"""The robot's description, kinematics and URDF: knotlab.robot against pybullet's own reading of it."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from knotlab import robot as rb
from knotlab.sim import robot_urdf as ru

GRIPPER_PARTS = ("gripper", "finger_a", "finger_b")
HAND_PARTS = (*GRIPPER_PARTS, "wrist_3_link")  # what gripper_clearance_m covers


@pytest.fixture(scope="module")
def sim():
    """A DIRECT pybullet client with the robot loaded at home: (client, body, index)."""
    client = p.connect(p.DIRECT)
    body, index = ru.load_robot(client)
    yield client, body, index
    p.disconnect(client)


def frame_pose(sim, link: str) -> np.ndarray:
    """World 4x4 of a URDF link frame (not its centre of mass) as pybullet computes it."""
    client, body, index = sim
    state = p.getLinkState(body, index[link], computeForwardKinematics=True, physicsClientId=client)
    t = np.eye(4)
    t[:3, :3] = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
    t[:3, 3] = state[4]
    return t


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(rb.rotation_log(a[:3, :3] @ b[:3, :3].T)))


def min_distance(sim, links_a, links_b, search_m: float = 0.5) -> float:
    """Smallest signed distance (m) between two groups of the robot's links, by getClosestPoints."""
    client, body, index = sim
    best = search_m
    for a in links_a:
        for b in links_b:
            pts = p.getClosestPoints(
                body, body, search_m, linkIndexA=index[a], linkIndexB=index[b], physicsClientId=client
            )
            best = min([best, *(pt[8] for pt in pts)])
    return best


# --- the joint vector -------------------------------------------------------------------------


def test_joint_vector_layout():
    assert len(rb.JOINT_NAMES) == rb.N_JOINTS == 14
    assert rb.JOINT_NAMES[:7] == (
        "left_shoulder_pan",
        "left_shoulder_lift",
        "left_elbow",
        "left_wrist_1",
        "left_wrist_2",
        "left_wrist_3",
        "left_gripper",
    )
    assert rb.JOINT_NAMES[7:] == tuple(n.replace("left", "right") for n in rb.JOINT_NAMES[:7])
    for array in (rb.JOINT_LOWER, rb.JOINT_UPPER, rb.JOINT_MAX_SPEED, rb.HOME_Q):
        assert array.shape == (14,)
    assert np.all(rb.JOINT_LOWER < rb.JOINT_UPPER)
    assert rb.JOINT_UPPER[[6, 13]].tolist() == [0.085, 0.085] and rb.JOINT_LOWER[[6, 13]].tolist() == [0, 0]
    assert rb.JOINT_UPPER[2] == pytest.approx(math.pi)  # elbow restricted as UR recommends
    assert rb.JOINT_UPPER[0] == pytest.approx(2 * math.pi)
    assert np.allclose(rb.JOINT_MAX_SPEED[rb.LEFT_ARM], math.radians(180))
    assert np.all((rb.HOME_Q >= rb.JOINT_LOWER) & (rb.HOME_Q <= rb.JOINT_UPPER))


@given(st.floats(-0.05, 0.2))
def test_finger_mapping_halves_and_clips(opening_m):
    a, b = rb.finger_positions_m(opening_m)
    assert a == b == pytest.approx(0.5 * min(max(opening_m, 0.0), 0.085))
    assert rb.opening_from_fingers_m(a, b) == pytest.approx(min(max(opening_m, 0.0), 0.085))


def test_urdf_joint_targets_round_trip():
    q = rb.clip_to_limits(np.random.default_rng(3).uniform(-3, 3, 14))
    targets = rb.urdf_joint_targets(q)
    assert len(targets) == 16
    assert np.allclose(rb.joint_vector_from_urdf(targets), q)


@settings(max_examples=50)
@given(st.tuples(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi)))
def test_rpy_and_quaternion_round_trip(rpy):
    rot = rb.rpy_matrix(rpy)
    assert np.allclose(rb.rpy_matrix(rb.matrix_rpy(rot)), rot, atol=1e-9)
    assert np.allclose(
        np.array(p.getMatrixFromQuaternion(rb.quaternion_xyzw(rot))).reshape(3, 3), rot, atol=1e-9
    )
    assert np.allclose(rb.rotation_exp(rb.rotation_log(rot)), rot, atol=1e-9)


# --- the URDF -----------------------------------------------------------------------------------


def test_write_urdf_to_path_and_cache(tmp_path, monkeypatch):
    assert ru.write_urdf(tmp_path / "sub" / "robot.urdf").read_text() == ru.urdf_text()
    monkeypatch.setenv("KNOTLAB_CACHE_DIR", str(tmp_path / "cache"))
    cached = ru.write_urdf()
    assert cached.parent == tmp_path / "cache" and cached.read_text() == ru.urdf_text()
    assert ru.write_urdf() == cached  # content-addressed: the same text is not written twice


def test_urdf_loads_with_names_and_limits(sim):
    client, body, index = sim
    movable = {}
    for i in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, i, physicsClientId=client)
        if info[2] != p.JOINT_FIXED:
            movable[info[1].decode()] = info
    assert set(movable) == set(rb.urdf_joint_targets(rb.HOME_Q))  # 12 arm + 4 finger joints
    for side in rb.SIDES:
        for k, name in enumerate(rb.urdf_arm_joint_names(side)):
            info = movable[name]
            assert info[2] == p.JOINT_REVOLUTE
            assert (info[8], info[9]) == pytest.approx((rb.ARM_LOWER_RAD[k], rb.ARM_UPPER_RAD[k]))
            assert info[10] == pytest.approx(rb.UR5E.joint_torque_nm[k])
            assert info[11] == pytest.approx(rb.JOINT_MAX_SPEED[rb.arm_slice(side)][k])
        for name in rb.finger_joint_names(side):
            info = movable[name]
            assert info[2] == p.JOINT_PRISMATIC
            assert (info[8], info[9]) == pytest.approx((0.0, 0.5 * rb.JOINT_UPPER[rb.gripper_index(side)]))
            assert info[11] == pytest.approx(0.5 * rb.JOINT_MAX_SPEED[rb.gripper_index(side)])
        for part in ("tcp", "fingertip", "finger_a", "finger_b", "gripper", "wrist_3_link"):
            assert rb.link_name(side, part) in index
    for name in (
        rb.BASE_LINK,
        rb.TORSO_LINK,
        rb.HEAD_LINK,
        rb.CAMERA_LINK,
        "left_tcp",
        "right_tcp",
        "right_fingertip",
        rb.PROXIMITY_LINK,
    ):
        assert name in index
    assert index[rb.BASE_LINK] == -1


def test_inertias_are_physically_sane():
    links, _ = ru.robot_model()
    total_arm = 0.0
    for link in links:
        com, moments, _ = ru.link_inertia(link)
        assert np.all(moments > 0)
        if link.shapes:
            # Triangle inequality of principal moments, and no needle-thin links.
            a, b, c = np.sort(moments)
            assert a + b >= c * (1 - 1e-9)
            assert a >= 1e-6
        if link.name.startswith("left_") and link.name.endswith("_link"):
            total_arm += link.mass_kg
    assert 16.0 < total_arm + rb.UR5E.base_mass_kg < 22.0  # UR5e: 20.6 kg


# --- forward kinematics -------------------------------------------------------------------------


def test_fk_matches_pybullet(sim):
    client, body, index = sim
    rng = np.random.default_rng(7)
    try:
        for _ in range(20):
            q = rng.uniform(rb.JOINT_LOWER, rb.JOINT_UPPER)
            ru.reset_posture(client, body, index, q)
            for side in rb.SIDES:
                q_arm = q[rb.arm_slice(side)]
                for frame, link in (("tcp", "tcp"), ("fingertip", "fingertip"), ("flange", "gripper")):
                    ours, theirs = rb.fk(side, q_arm, frame), frame_pose(sim, rb.link_name(side, link))
                    assert np.linalg.norm(ours[:3, 3] - theirs[:3, 3]) < 1e-3
                    assert rotation_angle(ours, theirs) < math.radians(0.05)
                frames = rb.arm_link_frames(side, q_arm)
                for ours, part in zip(frames, rb.ARM_LINKS, strict=True):
                    assert np.allclose(ours, frame_pose(sim, rb.link_name(side, part)), atol=1e-6)
            assert np.allclose(ru.read_posture(client, body, index), q)
    finally:
        ru.reset_posture(client, body, index, rb.HOME_Q)


def test_jacobian_matches_finite_differences():
    q = np.array(rb.HOME_Q[rb.LEFT_ARM]) + 0.1
    jac = rb.jacobian("left", q)
    eps = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = eps
        plus, minus = rb.fk("left", q + dq), rb.fk("left", q - dq)
        assert np.allclose((plus[:3, 3] - minus[:3, 3]) / (2 * eps), jac[:3, i], atol=1e-6)
        assert np.allclose(rb.rotation_log(plus[:3, :3] @ minus[:3, :3].T) / (2 * eps), jac[3:, i], atol=1e-6)


# --- inverse kinematics -------------------------------------------------------------------------


def test_ik_reaches_random_poses_in_the_work_area():
    rng = np.random.default_rng(11)
    for k in range(20):
        side = rb.SIDES[k % 2]
        home = np.array(rb.HOME_Q[rb.arm_slice(side)])
        target = rb.fk(side, home + rng.uniform(-0.6, 0.6, 6))
        result = rb.solve_ik(side, target, home)  # its speed: bench/kinematics.py
        assert result.success
        assert result.position_error_m < 1e-3 and result.orientation_error_rad < math.radians(0.5)
        assert np.all((result.q_rad >= rb.ARM_LOWER_RAD) & (result.q_rad <= rb.ARM_UPPER_RAD))
        reached = rb.fk(side, result.q_rad)  # check the claim independently of the solver
        assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) < 1e-3
        assert rotation_angle(reached, target) < math.radians(0.5)


def test_ik_reaches_the_work_box_from_home():
    """Cartesian targets in the documented work box (x 0.40-0.60, |y| 0-0.45 on the arm's own
    side, z 0.85-1.15 m, approach within 25 deg of forward), solved from the home posture."""
    rng = np.random.default_rng(4)
    for k in range(20):
        side = rb.SIDES[k % 2]
        sign = 1.0 if side == "left" else -1.0
        target = rb.WORK_POSE.target(side)
        target[:3, 3] = (rng.uniform(0.40, 0.60), sign * rng.uniform(0.0, 0.45), rng.uniform(0.85, 1.15))
        axis = rng.normal(size=3)
        tilt = rb.rotation_exp(axis / np.linalg.norm(axis) * math.radians(rng.uniform(0, 25)))
        target[:3, :3] = tilt @ target[:3, :3]
        result = rb.solve_ik(side, target, rb.HOME_Q[rb.arm_slice(side)])
        assert result.success, (side, target[:3, 3])


def test_ik_from_a_nearby_seed_stays_on_its_branch():
    home = np.array(rb.HOME_Q[rb.RIGHT_ARM])
    q = home + np.array([0.1, -0.1, 0.1, 0.05, -0.1, 0.2])
    result = rb.solve_ik("right", rb.fk("right", q), home)
    assert result.success and np.allclose(result.q_rad, q, atol=1e-3)


@pytest.mark.parametrize("position", [(2.0, 0.0, 1.0), (0.0, 0.0, 3.0), (0.45, 0.2, -1.0)])
def test_ik_unreachable_reports_failure(position):
    target = rb.grasp_pose(position, (1, 0, 0), (0, 1, 0))
    result = rb.solve_ik("left", target, rb.HOME_Q[rb.LEFT_ARM])
    assert not result.success
    assert result.position_error_m > 0.1
    assert np.all(np.isfinite(result.q_rad))
    assert np.all((result.q_rad >= rb.ARM_LOWER_RAD) & (result.q_rad <= rb.ARM_UPPER_RAD))


def test_grasp_pose_is_a_right_handed_frame():
    t = rb.grasp_pose((0.4, 0.1, 1.0), (2.0, 0.0, 0.0), (0.3, 1.0, 0.0))  # finger axis not orthogonal
    assert np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3)) and np.linalg.det(t[:3, :3]) == pytest.approx(1)
    assert np.allclose(t[:3, 2], (1, 0, 0)) and np.allclose(t[:3, 1], (0, 1, 0))
    with pytest.raises(ValueError):
        rb.grasp_pose((0, 0, 0), (1, 0, 0), (2, 0, 0))


def test_solve_posture_for_both_hands():
    left, right = rb.WORK_POSE.target("left"), rb.WORK_POSE.target("right")
    left[:3, 3] += (0.05, 0.05, 0.05)
    right[:3, 3] += (0.05, -0.05, -0.05)
    result = rb.solve_posture(left, right, rb.HOME_Q, left_opening_m=0.0, right_opening_m=0.04)
    assert result.success and result.q[6] == 0.0 and result.q[13] == 0.04
    got_l, got_r = rb.fk_tcp(result.q)
    assert np.allclose(got_l[:3, 3], left[:3, 3], atol=1e-3) and np.allclose(
        got_r[:3, 3], right[:3, 3], atol=1e-3
    )


# --- home posture -------------------------------------------------------------------------------


def test_home_is_the_work_pose(sim):
    for side in rb.SIDES:
        tcp = rb.fk(side, rb.HOME_Q[rb.arm_slice(side)])
        target = rb.WORK_POSE.target(side)
        assert np.linalg.norm(tcp[:3, 3] - target[:3, 3]) < 1e-4
        assert rotation_angle(tcp, target) < math.radians(0.05)
        assert tcp[0, 3] > rb.BODY.torso_width_m + 0.2  # in front of the body
        assert tcp[2, 3] == pytest.approx(rb.NOMINAL_TABLE_TOP_Z_M + 0.30, abs=1e-4)
        assert np.allclose(tcp[:3, 2], (1, 0, 0), atol=1e-4)  # fingers point forward
        assert abs(tcp[2, 1]) < 1e-4  # finger axis horizontal
    assert rb.tcp_distance_m(rb.HOME_Q) == pytest.approx(0.35, abs=1e-3)


def test_home_fingers_are_open_half_each(sim):
    client, body, index = sim
    for side in rb.SIDES:
        for name in rb.finger_joint_names(side):
            assert p.getJointState(body, index[name], physicsClientId=client)[0] == pytest.approx(0.0425)
        # The pads' inner faces (finger frames' y = 0) are the opening apart along the finger axis.
        a, b = (
            frame_pose(sim, rb.link_name(side, "finger_a")),
            frame_pose(sim, rb.link_name(side, "finger_b")),
        )
        axis = frame_pose(sim, rb.link_name(side, "gripper"))[:3, 1]
        assert (a[:3, 3] - b[:3, 3]) @ axis == pytest.approx(0.085, abs=1e-6)


def test_home_has_no_collisions(sim):
    client, body, index = sim
    left_hand = [rb.link_name("left", part) for part in GRIPPER_PARTS]
    right_hand = [rb.link_name("right", part) for part in GRIPPER_PARTS]
    arm = {s: [rb.link_name(s, part) for part in (*rb.ARM_LINKS, *GRIPPER_PARTS)] for s in rb.SIDES}
    body_links = [rb.BASE_LINK, rb.TORSO_LINK, rb.HEAD_LINK]
    assert min_distance(sim, left_hand, right_hand) > 0.15
    assert min_distance(sim, arm["left"], arm["right"]) > 0.1
    for side in rb.SIDES:
        assert min_distance(sim, arm[side][2:], body_links) > 0.05  # from the forearm on
    assert rb.gripper_clearance_m(rb.HOME_Q) > 0.1
    # And pybullet's own contact pass finds nothing with the exclusions load_robot sets.
    p.stepSimulation(physicsClientId=client)
    assert p.getContactPoints(body, body, physicsClientId=client) == ()
    ru.reset_posture(client, body, index, rb.HOME_Q)


def test_camera_looks_at_both_hands(sim):
    cam = frame_pose(sim, rb.CAMERA_LINK)
    half_fov = math.radians(0.5 * rb.BODY.camera_fov_deg)
    for side in rb.SIDES:
        tcp = rb.fk(side, rb.HOME_Q[rb.arm_slice(side)])[:3, 3]
        local = cam[:3, :3].T @ (tcp - cam[:3, 3])  # x forward, y left, z up
        assert local[0] > 0.3
        assert abs(math.atan2(local[1], local[0])) < 0.8 * half_fov
        assert abs(math.atan2(local[2], local[0])) < 0.8 * half_fov


def test_gripper_clearance_matches_pybullet_side_by_side(sim):
    """Hands slid together along y at the work pose: palms facing, so the boxes are exact."""
    client, body, index = sim
    left_hand = [rb.link_name("left", part) for part in HAND_PARTS]
    right_hand = [rb.link_name("right", part) for part in HAND_PARTS]
    try:
        for gap_y in (0.30, 0.20, 0.15, 0.12, 0.08):
            left, right = rb.WORK_POSE.target("left"), rb.WORK_POSE.target("right")
            left[1, 3], right[1, 3] = 0.5 * gap_y, -0.5 * gap_y
            posture = rb.solve_posture(left, right)
            assert posture.success
            ru.reset_posture(client, body, index, posture.q)
            assert rb.gripper_clearance_m(posture.q) == pytest.approx(
                min_distance(sim, left_hand, right_hand), abs=1e-3
            )
    finally:
        ru.reset_posture(client, body, index, rb.HOME_Q)


def test_gripper_clearance_is_a_lower_bound(sim):
    """Random hands brought close together: never more than pybullet's distance, and negative
    whenever pybullet finds the hands overlapping."""
    client, body, index = sim
    left_hand = [rb.link_name("left", part) for part in HAND_PARTS]
    right_hand = [rb.link_name("right", part) for part in HAND_PARTS]
    rng = np.random.default_rng(5)
    checked = overlapping = 0
    try:
        while checked < 30:
            q = np.array(rb.HOME_Q)
            q[rb.LEFT_ARM] += rng.uniform(-0.4, 0.4, 6)
            q[rb.RIGHT_ARM] += rng.uniform(-0.4, 0.4, 6)
            q[[rb.LEFT_GRIPPER, rb.RIGHT_GRIPPER]] = rng.uniform(0.0, 0.085, 2)
            target = rb.fk("left", q[rb.LEFT_ARM])
            target[:3, 3] = rb.fk("right", q[rb.RIGHT_ARM])[:3, 3] + (0, 0.1, 0) + rng.uniform(-0.12, 0.12, 3)
            result = rb.solve_ik("left", target, q[rb.LEFT_ARM])
            if not result.success:
                continue
            q[rb.LEFT_ARM] = result.q_rad
            ru.reset_posture(client, body, index, q)
            real, ours = min_distance(sim, left_hand, right_hand), rb.gripper_clearance_m(q)
            assert ours <= real + 1e-4  # pybullet's own GJK tolerance is about 0.1 mm
            assert ours >= real - 0.03  # boxes round the cylinders cost at most a few cm
            if real < -1e-3:
                overlapping += 1
                assert ours < 0
            checked += 1
        assert overlapping > 0  # the sample did test the overlapping case
    finally:
        ru.reset_posture(client, body, index, rb.HOME_Q)


# --- gripper control ----------------------------------------------------------------------------


def test_gripper_closes_within_a_second():
    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        p.setTimeStep(1 / 240, physicsClientId=client)
        body, index = ru.load_robot(client)
        target = np.array(rb.HOME_Q)
        target[[rb.LEFT_GRIPPER, rb.RIGHT_GRIPPER]] = 0.0
        closed_at = None
        for step in range(240):
            ru.drive_posture(client, body, index, target)  # arms hold home, fingers close
            p.stepSimulation(physicsClientId=client)
            q = ru.read_posture(client, body, index)
            if closed_at is None and q[rb.LEFT_GRIPPER] < 1e-3 and q[rb.RIGHT_GRIPPER] < 1e-3:
                closed_at = (step + 1) / 240
        assert closed_at is not None and closed_at < 1.0
        assert np.abs(q[[6, 13]]).max() < 1e-3
        assert np.abs(q[rb.LEFT_ARM] - rb.HOME_Q[rb.LEFT_ARM]).max() < 0.01  # arms held under gravity
    finally:
        p.disconnect(client)


def test_drive_posture_reaches_a_target_at_the_speed_limit():
    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        body, index = ru.load_robot(client)
        # Pull the hands 0.2 m apart and 0.1 m up, a move of action 3's kind, free of collisions.
        left, right = rb.WORK_POSE.target("left"), rb.WORK_POSE.target("right")
        left[:3, 3] += (0.0, 0.1, 0.1)
        right[:3, 3] += (0.0, -0.1, 0.1)
        posture = rb.solve_posture(left, right, rb.HOME_Q)
        assert posture.success
        target = posture.q
        assert np.abs(target - rb.HOME_Q).max() > 0.35  # more than 0.1 s of travel at the limit
        for _ in range(24):  # 0.1 s: at 180 deg/s a joint moves at most 0.31 rad
            ru.drive_posture(client, body, index, target)
            p.stepSimulation(physicsClientId=client)
        moved = np.abs(ru.read_posture(client, body, index) - rb.HOME_Q)
        assert moved.max() <= math.pi * 0.1 + 0.01
        for _ in range(216):
            ru.drive_posture(client, body, index, target)
            p.stepSimulation(physicsClientId=client)
        assert np.abs(ru.read_posture(client, body, index) - target).max() < 0.01
        assert p.getContactPoints(body, body, physicsClientId=client) == ()
    finally:
        p.disconnect(client)
