"""A bowknot whose action 2 is the paper's proximity-guided grasp: a measuring probe, not shipped.

    python scripts/bow_grab_probe.py 20000-20009                 # the settings below, judged
    python scripts/bow_grab_probe.py 20004,20005 arch_m=0.25      # one setting changed
    python scripts/bow_grab_probe.py --clearance                  # where the right can reach (no rope)

Issue 11 asks for a grasp in action 2 guided by the proximity value; the shipped bowknot (session
11) has the right's bight laid in its gap. This probe lays its own start and plays its own plan
over the shipped world, expert and judge (docs/motions.md, "Session 13"):

* start: the left hand level (pitch 0), its turn at the finger base, the right tail's bight laid
  along its gap (as session 11's); the right hand as the scenario's (75 deg up) with its turn wound
  as the left's; the right tail arched ``arch_m`` above the hands' midpoint over to the left; the
  left tail from the left turn down over the box's top, down its outer side and along the table;
* action 1: the left closes on the bight in its gap (checked from the state, closed again if missed);
* action 2: the right levels its fingers pointing inward (``yaw_deg``), goes behind the left tail's
  link nearest ``grab_z_m``, creeps along its fingers 6 mm a control step until its fingertip
  sensor sees the rope, advances 18 mm (the rope at the pads' centre), closes; if the state says
  it holds nothing, it backs off and creeps again (twice at most);
* action 3: both tip their fingers straight down (each turn slides off over what the hand holds),
  the right moving ``right_withdraw_dy_m`` outward meanwhile, then they draw apart; the judge.

Each trial prints its verdict, the policy's log (which links the hands hold, the proximity reading
when the creep stopped) and, with ``trace=1``, per control step: the segment, the rope's knot type,
the rope links on the right's fingers (``r...``) and in action 3 the knot types of the pieces cut
at the two grasped links (``[left piece, right piece]``: both trefoil for a bow). Develop on seeds
>= 20000 only.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace

import numpy as np
import pybullet as p

from knotlab import robot as rb
from knotlab.inproc import run_trial
from knotlab.messages import TrialSpec
from knotlab.policy import motions as mo
from knotlab.policy.expert import ExpertPolicy
from knotlab.sim import scenario as sc
from knotlab.sim import world as world_module
from knotlab.sim.world import World
from knotlab.topology import analyse

#: the probe's settings (``key=value`` on the command line changes one)
P: dict[str, float] = {
    "left_tail_m": 0.60,  # left tail from its turn: over the box, the rest on the table
    "arch_m": 0.18,  # the right tail's arch over to the left hand, above the hands' midpoint
    "yaw_deg": 90.0,  # the right's level fingers point this far from forward toward the left hand
    "grab_z_m": 0.92,  # the left tail's link nearest this height is the one gone for
    "open_m": 0.020,  # the right's opening for the grasp (34 mm let its own turn into the gap)
    "around_back_m": 0.05,  # the approach comes from this far back along the fingers
    "withdraw_steps": 12,
    "right_withdraw_dy_m": -0.05,  # the right moves outward as it withdraws (keeps the hands apart)
    "apart_steps": 6,
    "left_apart_m": 0.06,
    "right_apart_y_m": -0.20,
    "trace": 0,
}


def _parse(args: list[str]) -> list[int]:
    seeds: list[int] = []
    for part in args[0].split(","):
        a, _, b = part.partition("-")
        seeds.extend(range(int(a), int(b or a) + 1))
    for arg in args[1:]:
        key, _, value = arg.partition("=")
        if key not in P:
            raise SystemExit(f"bow_grab_probe: unknown setting {key!r}; known: {sorted(P)}")
        P[key] = type(P[key])(float(value))
    if min(seeds) < 20000:
        raise SystemExit("bow_grab_probe: develop on seeds >= 20000 (100-119 are the evaluation seeds)")
    return seeds


def _left_level_posture(geometry: sc.SceneGeometry) -> np.ndarray:
    """The scenario's start posture with the left hand level (fingers pointing forward)."""
    z = geometry.table_top_z_m + geometry.initial_tcp_height_m
    lx, ly, _ = rb.WORK_POSE.left_tcp_m
    rx, ry, _ = rb.WORK_POSE.right_tcp_m
    c, s = math.cos(geometry.hook_pitch_rad), math.sin(geometry.hook_pitch_rad)
    left = rb.grasp_pose((lx, ly, z), (1.0, 0.0, 0.0), rb.WORK_POSE.left_finger_axis)
    right = rb.grasp_pose((rx, ry, z), (c, 0.0, s), rb.WORK_POSE.right_finger_axis)
    sol = rb.solve_posture(
        left,
        right,
        rb.HOME_Q,
        left_opening_m=geometry.initial_opening_m,
        right_opening_m=geometry.initial_opening_m,
    )
    assert sol.success, "the left-level start posture is out of reach"
    q = sol.q.copy()
    q.setflags(write=False)
    return q


def _start(variation, g, params, q, links=None):
    """The probe's rope path (left end first) and the rope laid along it."""
    r = params.radius_m
    left_turn = sc._wrap(
        "left", q, g.hook_base_m, g.hook_advance_m, g.wrap_turns, g.initial_opening_m, r, True
    )
    right_turn = sc._wrap(
        "right", q, g.hook_base_m, g.hook_advance_m, g.wrap_turns, g.initial_opening_m, r, True
    )
    box_left, box_right, floor_z = sc._under_the_box(variation, g, r)
    bx = g.box_centre_xy_m[0] + variation.box_offset_xy_m[0]
    by = g.box_centre_xy_m[1] + variation.box_offset_xy_m[1]
    _, hy, hz = g.box_half_extents_m
    top = g.table_top_z_m + 2 * hz + r + 0.002
    shift = float(np.clip(variation.hang_shift_m, -0.1, 0.1))
    mid = 0.5 * (sc._finger_frame("left", q)[0] + sc._finger_frame("right", q)[0])
    high = mid + np.array([0.0, 0.0, P["arch_m"]])
    edges = [
        np.array([bx, by + hy + r, top]),
        np.array([bx, by - hy - r, top]),
        np.array([bx, by - hy - 2 * r, floor_z]),
    ]
    used = sc.polyline_length_m(np.array([left_turn[-1], *edges]))
    on_table = max(0.05, P["left_tail_m"] + shift - used)
    tail = [left_turn[-1], *edges, edges[-1] + np.array([on_table, 0.0, 0.0])]
    right_bight = sc._bight_along_gap("left", q, g, g.bow_tail_m - shift, floor_z)
    pts = [*tail[::-1], *left_turn[::-1], box_left, box_right, *right_turn, high, *right_bight]
    dense = sc._dense(pts, step_m=0.004)
    most = int(sc.polyline_length_m(dense) / params.spacing_m)
    for n in range(most, most - 12, -1):
        try:
            joints = sc.resample_chain(dense, n, params.spacing_m)
        except ValueError:
            continue
        return replace(params, length_m=n * params.spacing_m, links=n), np.ascontiguousarray(joints)
    raise ValueError("the probe's rope path does not fit a chain")


class BowGrab(ExpertPolicy):
    """The probe's plan (module docstring), on the expert's segment player and grasp checks."""

    def reset(self, spec: TrialSpec) -> None:
        super().reset(spec)
        left, right = mo.START["left"], mo.START["right"]
        level = right.moved(pitch_rad=0.0, yaw_rad=math.radians(P["yaw_deg"]))
        self.plan = [
            mo.Segment("initial", left, right, mo.HOOK_M, mo.HOOK_M, 2, "hold"),
            mo.Segment("action1", left, right, mo.CLOSED_M, mo.HOOK_M, 1, "left_close"),
            mo.Segment("action1", left, right, mo.CLOSED_M, mo.HOOK_M, 1, "left_hold"),
            self._check_close("left", "action1"),
            mo.Segment("action2", left, level, mo.CLOSED_M, P["open_m"], 6, "right_level"),
            self._plan_approach,
            self._creep_on(),
            self._plan_centre_close,
            self._check_grasp,
            self._plan_withdraw,
        ]

    def _aim(self) -> mo.HandPose:
        """Behind the strand's link (re-read at every step), the fingers pointing inward."""
        at = mo.HandPose(tuple(self._rope()[self.hanging_link]), 0.0, math.radians(P["yaw_deg"]))
        return at.moved(*(-at.approach() * (mo.TIP_FROM_TCP_M + mo.HANGING_BACK_M)))

    def _plan_approach(self) -> list[mo.Segment]:
        pts = self._rope()
        near = [i for i in range(2, 45) if -0.01 <= pts[i][1] <= 0.12 and pts[i][2] > 0.81]
        self.hanging_link = min(near, key=lambda i: abs(pts[i][2] - P["grab_z_m"]))
        self.log.append(f"left tail's link {self.hanging_link} at {np.round(pts[self.hanging_link], 3)}")
        pre = self._aim()
        back = pre.moved(*(-pre.approach() * P["around_back_m"]))
        return [
            mo.Segment("action2", self.player.left, back, mo.CLOSED_M, P["open_m"], 4, "right_around"),
            mo.Segment("action2", self.player.left, pre, mo.CLOSED_M, P["open_m"], 3, "right_behind"),
        ]

    def _creep_on(self):
        """Along the fingers (the yawed approach), 6 mm a step, until the sensor sees the rope."""
        limit = round(0.06 / mo.PROXIMITY_STEP_M)

        def step() -> list:
            done = round(self.creep_m / mo.PROXIMITY_STEP_M)
            if self._obs.proximity > 0.0 or done >= limit:
                self.log.append(f"proximity {self._obs.proximity:.2f} after {self.creep_m * 1000:.0f} mm")
                return []
            self.creep_m = (done + 1) * mo.PROXIMITY_STEP_M
            base = self._aim()
            pose = base.moved(*(base.approach() * self.creep_m))
            return [
                mo.Segment("action2", self.player.left, pose, *self.player.opening, 1, "right_creep"),
                step,
            ]

        def first() -> list:
            self.creep_m = 0.0
            return step()

        return first

    def _plan_centre_close(self) -> list[mo.Segment]:
        r = self.player.right
        at = r.moved(*(r.approach() * mo.CENTRE_ADVANCE_M))
        return [
            mo.Segment("action2", self.player.left, at, mo.CLOSED_M, P["open_m"], 2, "right_centre"),
            mo.Segment("action2", self.player.left, at, mo.CLOSED_M, mo.CLOSED_M, 2, "right_close"),
        ]

    def _check_grasp(self) -> list:
        held = self.state.grasped_link[1]
        if held >= 0 or self.right_retries >= 2:
            self.log.append(f"right holds link {held} after {self.right_retries} retries")
            return []
        self.right_retries += 1
        left, r = self.player.left, self.player.right
        back = r.moved(*(-r.approach() * (mo.CENTRE_ADVANCE_M + mo.HANGING_BACK_M)))
        return [
            mo.Segment("action2", left, r, mo.CLOSED_M, P["open_m"], 1, "right_reopen"),
            mo.Segment("action2", left, back, mo.CLOSED_M, P["open_m"], 3, "right_back_off"),
            lambda: [
                mo.Segment(
                    "action2", self.player.left, self._aim(), mo.CLOSED_M, P["open_m"], 3, "right_behind"
                ),
                self._creep_on(),
                self._plan_centre_close,
                self._check_grasp,
            ],
        ]

    def _plan_withdraw(self) -> list[mo.Segment]:
        left, right = self.player.left, self.player.right
        out_r = right.moved(dy=P["right_withdraw_dy_m"], pitch_rad=mo.WITHDRAW_PITCH_RAD)
        out_l = left.moved(pitch_rad=mo.WITHDRAW_PITCH_RAD)
        apart_l = out_l.moved(dy=P["left_apart_m"])
        apart_r = out_r.moved(dy=P["right_apart_y_m"] - out_r.pos[1])
        c = mo.CLOSED_M
        return [
            mo.Segment("action3", out_l, out_r, c, c, int(P["withdraw_steps"]), "withdraw"),
            mo.Segment("action3", apart_l, apart_r, c, c, int(P["apart_steps"]), "apart"),
            mo.Segment("action3", apart_l, apart_r, c, c, 2, "hold"),
        ]


class Traced:
    """Wraps the plan: per control step, what ``trace=1`` prints (module docstring)."""

    privileged, name = True, "bow-grab-probe"

    def __init__(self, policy: BowGrab, world: World):
        self.policy, self.world, self.lines = policy, world, []

    def reset(self, spec):
        self.policy.reset(spec)
        self.lines = []

    def observe_state(self, state):
        self.policy.observe_state(state)

    def act(self, obs):
        cmd = self.policy.act(obs)
        if P["trace"]:
            w, seg = self.world, self.policy.player.segment
            pts = w.rope.centreline()
            ids = list(w.rope.body_ids)
            fingers = {w.index["right_finger_a"], w.index["right_finger_b"], w.index["right_gripper"]}
            on = sorted(
                {
                    ids.index(c[2])
                    for c in p.getContactPoints(bodyA=w.robot, physicsClientId=w.client)
                    if c[3] in fingers and c[2] in ids
                }
            )
            held = list(w.privileged_state().grasped_link)
            line = f"{obs.step}:{seg.label if seg else ''}:{analyse(pts, projections=5, seed=1).knot[0]}:r{','.join(map(str, on))}"
            if seg is not None and seg.phase == "action3" and min(held) >= 0:
                right, left = held[1], held[0]
                lo, hi = sorted((left, right))
                cut = [
                    analyse(pts[a : b + 1], projections=5, seed=1).knot[0]
                    for a, b in ((0, hi), (lo, len(pts) - 1))
                ]
                line += "[" + "".join(cut) + "]"
            self.lines.append(line)
        return cmd

    def hidden_state(self):
        return None

    @property
    def model_id(self):
        return ""


def clearance() -> None:
    """The right's level poses (fingers forward, x = 0.44 m) against the left arm and the torso, with
    the left at the scenario's start pitch (75 deg up) and level: the closest approach of their links."""
    from knotlab.sim.robot_urdf import load_robot, reset_posture

    cid = p.connect(p.DIRECT)
    body, index = load_robot(cid)
    names = {
        j: p.getJointInfo(body, j, physicsClientId=cid)[12].decode()
        for j in range(p.getNumJoints(body, physicsClientId=cid))
    }
    right = [j for j, n in names.items() if n.startswith("right")]
    other = [j for j, n in names.items() if n.startswith("left")]
    for pitch, yaw in ((75.0, 0.0), (0.0, 0.0), (0.0, P["yaw_deg"])):
        left = mo.HandPose(mo.START["left"].pos, math.radians(pitch))
        print(
            f"left pitched {pitch:.0f} deg, the right level with yaw {yaw:.0f} deg: closest approach (cm)"
            " of the right's links to the left arm's, by y (rows) and z"
        )
        for y in (0.0, 0.04, 0.08, 0.12):
            row = []
            for z in (0.82, 0.86, 0.90, 0.94):
                pose = mo.HandPose((0.44, y, z), 0.0, math.radians(yaw))
                q = mo.solve(left, pose, mo.HOOK_M, P["open_m"], rb.HOME_Q)
                reset_posture(cid, body, index, q)
                p.performCollisionDetection(physicsClientId=cid)
                d = min(
                    (
                        c[8]
                        for a in right
                        for b in other
                        for c in p.getClosestPoints(body, body, 0.2, a, b, physicsClientId=cid)
                    ),
                    default=0.2,
                )
                row.append(f"z {z:.2f}: {d * 100:5.1f}")
            print(f"  y {y:.2f}  " + "  ".join(row))


def main(argv: list[str]) -> None:
    if argv and argv[0] == "--clearance":
        clearance()
        return
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        print("settings:", P)
        return
    seeds = _parse(argv)
    sc._bow_crossed_bights = _start  # the scenario lays the probe's start for a bowknot
    world_module.initial_posture = _left_level_posture
    mo.START["left"] = mo.HandPose(mo.START["left"].pos, 0.0)
    print("settings:", P)
    bows = 0
    for seed in seeds:
        world = World()
        policy = BowGrab()
        traced = Traced(policy, world)
        t0 = time.perf_counter()
        res = run_trial(world, traced, TrialSpec(f"bow-grab-{seed}", knot="bowknot", seed=seed))
        bows += bool(res.success)
        print(
            f"seed={seed} knot={res.knot_found} success={res.success} reason={res.reason!r} wall={time.perf_counter() - t0:.0f}s"
        )
        print("  log:", policy.log, f"held back {policy.held_back} steps")
        if traced.lines:
            print("  trace:", " ".join(traced.lines))
        sys.stdout.flush()
        world.close()
    print(f"bows {bows} of {len(seeds)}")


if __name__ == "__main__":
    main(sys.argv[1:])
