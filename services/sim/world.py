"""The pybullet world: the dual-arm robot, the rope, the table and box, the sensors, the judge.

Library code with no bus in it. ``World.reset(spec) -> Observation`` builds the paper's initial
state for a TrialSpec and lets it settle; ``World.step(command) -> Observation`` passes the 14 joint
targets through a safety layer and runs one control period of physics; ``World.privileged_state()``
is the rope and box for the expert and analysis; ``World.judge() -> Result`` reads the knot from the
rope's centreline alone (see :mod:`knotlab.sim.judge`). Same spec and seed -> bit-identical
observations: everything random is drawn from generators seeded by the spec.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from knotlab import robot as rb
from knotlab.messages import Command, Event, Observation, Result, State, TrialSpec

from . import physics
from .judge import JudgeSettings, judge_rope
from .robot_urdf import drive_posture, load_robot, read_posture, write_urdf
from .rope import Rope, RopeParams
from .scenario import (
    NOMINAL,
    Randomisation,
    SceneGeometry,
    Variation,
    initial_openings,
    initial_posture,
    initial_rope,
    rope_params,
    sample_variation,
)
from .sensors import BodyCamera, CameraSettings, ProximitySensor, overview_rgb


@dataclass(frozen=True)
class GraspSettings:
    """How a closing gripper takes hold of the rope (docs/world.md)."""

    force_n: float = 10.0  # the grasp constraint's force limit: a harder pull slips; above ~10 N strands pull through each other (docs/rope.md)
    slip_m: float = 0.006  # a grasped link this far from where it was taken has slipped out
    close_below_m: float = 0.030  # a gripper commanded below this opening tries to grasp
    release_above_m: float = 0.036  # and one commanded above this lets go
    squeeze_margin_m: float = 0.0015  # fingers closed to within this of the rope's diameter: a grasp
    check_every_steps: int = 4  # physics steps between grasp checks (60 Hz)
    # a hand closed on nothing and opened again this far past the rope's diameter has missed
    miss_reopen_m: float = 0.005


@dataclass(frozen=True)
class SafetySettings:
    """What stands between a policy's targets and the joints."""

    speed_scale: float = 1.0  # a target may jump at most max speed x control period x this


@dataclass(frozen=True)
class WorldConfig:
    """Every knob of the world in one typed, frozen object."""

    physics: physics.PhysicsSettings = field(default_factory=physics.PhysicsSettings)
    camera: CameraSettings = field(default_factory=CameraSettings)
    scene: SceneGeometry = field(default_factory=SceneGeometry)
    randomisation: Randomisation = field(default_factory=Randomisation)
    grasp: GraspSettings = field(default_factory=GraspSettings)
    safety: SafetySettings = field(default_factory=SafetySettings)
    judge: JudgeSettings = field(default_factory=JudgeSettings)
    drive_every_steps: int = 4  # physics steps between joint-target updates (60 Hz servo)


class World:
    """One pybullet client running one trial at a time."""

    def __init__(self, config: WorldConfig | None = None):
        self.config = config or WorldConfig()
        self.client = p.connect(p.DIRECT)
        self._urdf = write_urdf()
        self.spec: TrialSpec | None = None
        self._events: list[Event] = []
        self.rope: Rope | None = None

    # ------------------------------------------------------------------ building a trial
    def reset(
        self,
        spec: TrialSpec,
        rope_polyline: np.ndarray | None = None,
        settle: bool = True,
        anchor: bool | None = None,
    ) -> Observation:
        """Build the initial state of ``spec`` (validated), let it settle, return the first observation.

        ``rope_polyline`` lays the rope along a given (n, 3) curve instead of the scenario's
        initial state, and ``settle=False`` skips the settling: both only for the judge's tests
        and negative controls, never for a trial. ``anchor`` ties the rope's middle to the box
        (default: only for the scenario's own rope).
        """
        if anchor is None:
            anchor = rope_polyline is None
        spec = spec.validated()
        cfg, cid = self.config, self.client
        self.spec = spec
        self._events = []
        seeds = np.random.SeedSequence(spec.seed).spawn(2)
        self._scene_rng = np.random.default_rng(seeds[0])
        self._noise_rng = np.random.default_rng(seeds[1])
        self.variation: Variation = (
            sample_variation(self._scene_rng, cfg.randomisation) if spec.randomise else NOMINAL
        )
        p.resetSimulation(physicsClientId=cid)
        physics.apply(cid, cfg.physics)
        self.dt_s = cfg.physics.time_step_s
        q0 = initial_posture(cfg.scene, spec.knot).copy()
        self.robot, self.index = load_robot(cid, self._urdf, q=q0)
        self._build_table_and_box()
        params: RopeParams = rope_params(spec, self.variation)
        scenario_rope = rope_polyline is None
        if scenario_rope:
            params, rope_polyline = initial_rope(spec, self.variation, cfg.scene, params, q0)
        self.rope = Rope(cid, params, rope_polyline)
        if anchor:
            self._tie_rope_to_box()
        self._rope_ids = set(self.rope.body_ids)
        self.camera = BodyCamera(cid, self.robot, self.index[rb.CAMERA_LINK], cfg.camera)
        self.proximity = ProximitySensor(cid, self.robot, self.index[rb.PROXIMITY_LINK])
        self._finger_links = {s: (self.index[f"{s}_finger_a"], self.index[f"{s}_finger_b"]) for s in rb.SIDES}
        self._palm_link = {s: self.index[f"{s}_gripper"] for s in rb.SIDES}
        self._grasp: dict[str, tuple[int, int, np.ndarray] | None] = {s: None for s in rb.SIDES}
        self._grip_floor: dict[str, float] = {}
        # missed grasps (events): a side opened since its last close is armed; closed on nothing
        # it is empty-handed; opened again so, its close missed (the hung start is not armed)
        self._armed = {side: False for side in rb.SIDES}
        self._empty_closed = {side: False for side in rb.SIDES}
        self._rope_on_fingers = {s: False for s in rb.SIDES}
        self._near = False
        self.target = q0.copy()
        # the overhand's right hand closes on the rope laid between its pads while the state settles
        if scenario_rope:
            self.target[rb.LEFT_GRIPPER], self.target[rb.RIGHT_GRIPPER] = initial_openings(spec, cfg.scene)
        self._servo = self.target.copy()
        self._drive()
        for k in range(int(round(cfg.scene.settle_s / self.dt_s)) if settle else 0):
            self._physics_step(update_grasp=(k % cfg.grasp.check_every_steps == 0))
        # grasps taken while settling belong to the initial state (privileged_state says which
        # links are held): the trial's events start with its "initial" phase
        self._events = []
        self.step_count = 0
        self.sim_time_s = 0.0
        self._update_contacts(emit=False)
        self._event("phase", "initial", knot=spec.knot, pattern=spec.pattern, rope=spec.rope)
        return self._observe()

    def _build_table_and_box(self) -> None:
        cid, g = self.client, self.config.scene
        hx, hy, hz = g.table_half_extents_m
        table_shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=cid)
        table_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=[0.62, 0.48, 0.34, 1], physicsClientId=cid
        )
        self.table = p.createMultiBody(
            0,
            table_shape,
            table_vis,
            [g.table_centre_xy_m[0], g.table_centre_xy_m[1], g.table_top_z_m - hz],
            physicsClientId=cid,
        )
        floor_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[2.5, 2.5, 0.005], rgbaColor=[0.8, 0.8, 0.78, 1], physicsClientId=cid
        )
        p.createMultiBody(0, -1, floor_vis, [0, 0, -0.005], physicsClientId=cid)
        # the box stands on two feet (front and back), leaving a tunnel along y for the rope's middle:
        # the rope passes under the box and cannot squirt out sideways or be pulled out upwards
        bx, by, bz = g.box_half_extents_m
        tunnel, foot = g.box_tunnel_height_m, g.box_foot_depth_m
        halves = [[bx, by, bz], [0.5 * foot, by, 0.5 * tunnel], [0.5 * foot, by, 0.5 * tunnel]]
        centres = [
            [0, 0, tunnel + bz],
            [bx - 0.5 * foot, 0, 0.5 * tunnel],
            [-bx + 0.5 * foot, 0, 0.5 * tunnel],
        ]
        box_shape = p.createCollisionShapeArray(
            [p.GEOM_BOX] * 3, halfExtents=halves, collisionFramePositions=centres, physicsClientId=cid
        )
        colour = [0.9, 0.75, 0.3, 1]
        box_vis = p.createVisualShapeArray(
            [p.GEOM_BOX] * 3,
            halfExtents=halves,
            visualFramePositions=centres,
            rgbaColors=[colour] * 3,
            physicsClientId=cid,
        )
        ox, oy = self.variation.box_offset_xy_m
        self.box = p.createMultiBody(
            g.box_mass_kg,
            box_shape,
            box_vis,
            [g.box_centre_xy_m[0] + ox, g.box_centre_xy_m[1] + oy, g.table_top_z_m + 0.0005],
            physicsClientId=cid,
        )
        p.changeDynamics(self.box, -1, lateralFriction=g.box_friction, physicsClientId=cid)

    def _tie_rope_to_box(self) -> None:
        """Tie the rope link under the box's centre to the box, as a rope tied to a parcel.

        Without it the rope slides through the tunnel like over a pulley, and any imbalance between
        the two sides pulls it off one hand (measured: 0 of 12 seeds still hung after 3 s).
        """
        assert self.rope is not None
        box_pos, box_orn = p.getBasePositionAndOrientation(self.box, physicsClientId=self.client)
        link, _ = self.rope.nearest_link(box_pos)
        pos, _ = p.getBasePositionAndOrientation(self.rope.body_ids[link], physicsClientId=self.client)
        inv_pos, inv_orn = p.invertTransform(box_pos, box_orn)
        local = p.multiplyTransforms(inv_pos, inv_orn, pos, [0, 0, 0, 1])[0]
        c = p.createConstraint(
            self.box,
            -1,
            self.rope.body_ids[link],
            -1,
            p.JOINT_POINT2POINT,
            [0, 0, 0],
            local,
            [0, 0, 0],
            physicsClientId=self.client,
        )
        p.changeConstraint(c, maxForce=200.0, physicsClientId=self.client)
        self.anchor_link = link

    # ------------------------------------------------------------------ running
    def _safe_targets(self, targets: np.ndarray) -> np.ndarray:
        """Clip to joint limits and limit the jump from the previous target to what the joints can do."""
        spec = self.spec
        assert spec is not None
        t = np.asarray(targets, dtype=np.float64)
        if t.shape != (rb.N_JOINTS,) or not np.all(np.isfinite(t)):
            self._event("warning", "bad_command", detail="targets not 14 finite values; holding")
            return self.target.copy()
        t = rb.clip_to_limits(t)
        max_jump = rb.JOINT_MAX_SPEED * (1.0 / spec.control_hz) * self.config.safety.speed_scale
        clipped = np.clip(t, self.target - max_jump, self.target + max_jump)
        if not np.allclose(clipped, t):
            self._event("warning", "target_jump_limited", max_excess=float(np.max(np.abs(clipped - t))))
        return clipped

    def step(self, command: Command) -> Observation:
        """Run one control period toward ``command.targets`` (after the safety layer)."""
        assert self.spec is not None and self.rope is not None, "reset() first"
        if command.phase:
            self._event("phase", command.phase)
        start, goal = self.target.copy(), self._safe_targets(command.targets)
        self.target = goal
        n = int(round(1.0 / (self.spec.control_hz * self.dt_s)))
        every = self.config.drive_every_steps
        for k in range(n):
            if k % every == 0:
                # servo along the straight line between targets, as a robot controller interpolates
                self._servo = start + (goal - start) * min(1.0, (k + every) / n)
                self._drive()
            self._physics_step(update_grasp=(k % self.config.grasp.check_every_steps == 0))
        self.step_count += 1
        self.sim_time_s = self.step_count / self.spec.control_hz
        return self._observe()

    def _physics_step(self, update_grasp: bool) -> None:
        assert self.rope is not None
        self.rope.before_step()
        p.stepSimulation(physicsClientId=self.client)
        if update_grasp:
            self._update_grasps()
            self._update_contacts(emit=True)

    def _observe(self) -> Observation:
        assert self.spec is not None
        joints = read_posture(self.client, self.robot, self.index)
        prox = self.proximity.read()
        if (prox > 0.0) != self._near:
            self._near = prox > 0.0
            self._event("proximity", "contact" if self._near else "clear", value=prox)
        image = self.camera.render(self.variation.lighting, self._noise_rng if self.spec.randomise else None)
        return Observation(
            self.spec.trial_id, self.step_count, self.sim_time_s, joints, prox, image, time.time_ns()
        )

    # ------------------------------------------------------------------ grasping
    def _rope_contacts(self, side: str) -> tuple[set[int], set[int]]:
        """Rope link indices touching finger a and finger b of ``side``."""
        touched = []
        for link in self._finger_links[side]:
            ids = {
                c[2]
                for c in p.getContactPoints(bodyA=self.robot, linkIndexA=link, physicsClientId=self.client)
                if c[2] in self._rope_ids
            }
            touched.append({self.rope.body_ids.index(b) for b in ids} if ids else set())
        return touched[0], touched[1]

    def _palm_com_pose(self, side: str) -> tuple[tuple, tuple]:
        # constraint frames are given relative to a link's centre of mass, not its URDF link frame
        s = p.getLinkState(
            self.robot, self._palm_link[side], computeForwardKinematics=1, physicsClientId=self.client
        )
        return s[0], s[1]

    def _link_in_palm(self, side: str, link: int) -> tuple[np.ndarray, tuple]:
        palm_pos, palm_orn = self._palm_com_pose(side)
        pos, orn = p.getBasePositionAndOrientation(self.rope.body_ids[link], physicsClientId=self.client)
        inv_pos, inv_orn = p.invertTransform(palm_pos, palm_orn)
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, pos, orn)
        return np.array(rel_pos), rel_orn

    def _between_pads(self, side: str, link: int) -> bool:
        """Whether a rope link's centre lies between the two pads of ``side`` (in the finger axis)."""
        a_link, b_link = self._finger_links[side]
        sa = p.getLinkState(self.robot, a_link, computeForwardKinematics=1, physicsClientId=self.client)
        sb = p.getLinkState(self.robot, b_link, computeForwardKinematics=1, physicsClientId=self.client)
        pa, pb = np.array(sa[4]), np.array(sb[4])
        c = np.array(
            p.getBasePositionAndOrientation(self.rope.body_ids[link], physicsClientId=self.client)[0]
        )
        axis = pb - pa
        length = float(np.linalg.norm(axis))
        if length < 1e-6:
            return False
        u = float(np.dot(c - pa, axis) / length**2)
        return 0.0 < u < 1.0

    def _opening_m(self, side: str) -> float:
        """The gripper's actual opening now, from its two finger joints."""
        a, b = rb.finger_joint_names(side)
        states = p.getJointStates(self.robot, [self.index[a], self.index[b]], physicsClientId=self.client)
        return rb.opening_from_fingers_m(states[0][0], states[1][0])

    def _update_grasps(self) -> None:
        cfg = self.config.grasp
        for side in rb.SIDES:
            opening_cmd = float(self._servo[rb.gripper_index(side)])
            held = self._grasp[side]
            if held is not None:
                cid_, link, rel = held
                if opening_cmd > cfg.release_above_m:
                    p.removeConstraint(cid_, physicsClientId=self.client)
                    self._grasp[side] = None
                    self._grip_floor.pop(side, None)
                    self._event("grasp", "released", side=side, link=link)
                    continue
                now, _ = self._link_in_palm(side, link)
                if float(np.linalg.norm(now - rel)) > cfg.slip_m:
                    p.removeConstraint(cid_, physicsClientId=self.client)
                    self._grasp[side] = None
                    self._grip_floor.pop(side, None)
                    self._event("grasp", "lost", side=side, link=link, reason="slipped")
                continue
            opening = self._track_miss(side)
            if opening_cmd >= cfg.close_below_m:
                continue
            # take hold only once the fingers have closed onto the rope: grabbing at the first touch
            # would fix the link where the still-closing pads then push it away (a false slip)
            if opening > self.rope.params.diameter_m + cfg.squeeze_margin_m:
                continue
            touch_a, touch_b = self._rope_contacts(side)
            both = touch_a & touch_b
            # a link pressed by both pads, or squeezed between neighbours pressed by one pad each
            candidates = sorted(both) or sorted({i for i in touch_a for j in touch_b if abs(i - j) <= 1})
            candidates = [i for i in candidates if self._between_pads(side, i)]
            if not candidates:
                continue
            link = candidates[len(candidates) // 2]
            rel_pos, rel_orn = self._link_in_palm(side, link)
            c = p.createConstraint(
                self.robot,
                self._palm_link[side],
                self.rope.body_ids[link],
                -1,
                p.JOINT_FIXED,
                [0, 0, 0],
                rel_pos.tolist(),
                [0, 0, 0],
                rel_orn,
                [0, 0, 0, 1],
                physicsClientId=self.client,
            )
            p.changeConstraint(c, maxForce=cfg.force_n, physicsClientId=self.client)
            self._grasp[side] = (c, link, rel_pos)
            self._empty_closed[side] = False
            self._grip_floor[side] = self._opening_m(side)
            self._event("grasp", "made", side=side, link=link)

    def _track_miss(self, side: str) -> float:
        """Emit ("grasp", "missed") when a hand that had opened closed on nothing and opened again:
        the paper's missed grasp, read from the fingers (so a learned policy's misses and its
        recoveries, a miss and then a grasp made, are counted like the expert's). Returns the
        hand's opening now (m), which the grasp check goes on with."""
        cfg, diameter = self.config.grasp, self.rope.params.diameter_m
        opening = self._opening_m(side)
        if opening >= diameter + cfg.miss_reopen_m:
            if self._empty_closed[side]:
                self._event("grasp", "missed", side=side)
            self._armed[side], self._empty_closed[side] = True, False
        elif self._armed[side] and opening <= diameter + cfg.squeeze_margin_m:
            self._armed[side], self._empty_closed[side] = False, True
        return opening

    def _update_contacts(self, emit: bool) -> None:
        for side in rb.SIDES:
            a, b = self._rope_contacts(side)
            on = bool(a or b) or self._grasp[side] is not None
            if emit and self._rope_on_fingers[side] and not on:
                self._event("rope", "off_fingers", side=side)
            self._rope_on_fingers[side] = on

    def release_all(self) -> None:
        """Let go of the rope with both hands (constraints removed, no events for the judge's own moves)."""
        for side in rb.SIDES:
            held = self._grasp[side]
            if held is not None:
                p.removeConstraint(held[0], physicsClientId=self.client)
                self._grasp[side] = None
        self._grip_floor.clear()

    # ------------------------------------------------------------------ reading
    def privileged_state(self) -> State:
        """Rope link positions, box pose and which rope link each hand holds (-1: none)."""
        assert self.spec is not None and self.rope is not None
        pos, orn = p.getBasePositionAndOrientation(self.box, physicsClientId=self.client)
        grasped = [self._grasp[s][1] if self._grasp[s] is not None else -1 for s in rb.SIDES]
        return State(
            self.spec.trial_id,
            self.step_count,
            self.sim_time_s,
            self.rope.link_positions().astype(np.float32),
            np.array([*pos, *orn]),
            grasped,
        )

    def drain_events(self) -> list[Event]:
        """Events since the last call, oldest first."""
        out, self._events = self._events, []
        return out

    def _event(self, kind: str, name: str, **detail: object) -> None:
        tid = self.spec.trial_id if self.spec else ""
        self._events.append(
            Event(
                tid,
                getattr(self, "step_count", 0),
                kind,
                name,
                getattr(self, "sim_time_s", 0.0),
                dict(detail),
            )
        )

    def overview_image(
        self,
        width_px: int = 640,
        height_px: int = 480,
        yaw_deg: float = 60.0,
        pitch_deg: float = -25.0,
        distance_m: float = 1.3,
        target: tuple[float, float, float] = (0.45, 0.0, 0.85),
    ) -> np.ndarray:
        """A larger view of the whole scene from beside the robot, for people (not a sensor)."""
        return overview_rgb(self.client, target, distance_m, yaw_deg, pitch_deg, width_px, height_px)

    # ------------------------------------------------------------------ judging
    def _drive(self) -> None:
        """Send the servo targets to the joints; a hand holding the rope stops closing at it, as a
        gripper with object detection does, instead of crushing the rope's links."""
        q = self._servo.copy()
        for side, floor in self._grip_floor.items():
            i = rb.gripper_index(side)
            q[i] = max(q[i], floor)
        drive_posture(self.client, self.robot, self.index, q)

    def hold_step(self) -> None:
        """One physics step holding the robot at its current target (for the judge's tug)."""
        self._drive()
        self._physics_step(update_grasp=False)

    def judge(self, observer: Callable[[str], None] | None = None) -> Result:
        """Open both hands, take the robot out of the rope's way, tug, and read the knot from the rope.
        ``observer(moment)`` is called before and after the tug (for pictures)."""
        assert self.spec is not None and self.rope is not None
        self._event("phase", "judge")
        result = judge_rope(self, self.config.judge, observer)
        self._event("judge", "done", success=result.success, knot=result.knot_found, reason=result.reason)
        return result

    def close(self) -> None:
        """Disconnect the physics client."""
        try:
            p.disconnect(physicsClientId=self.client)
        except p.error:
            pass
