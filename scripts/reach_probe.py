"""Check a two-hand pose pair before trying it with the rope: reach, IK continuity, arm-arm and
arm-table distances, measured on the pybullet robot itself (not only the grippers' boxes).

    python scripts/reach_probe.py --left 0.45,0.0,0.93,30,0 --right 0.43,0.05,0.79,35,0
    python scripts/reach_probe.py --left 0.50,0.03,0.94,30,-60 --right 0.53,0.07,0.80,0,60
    python scripts/reach_probe.py --scan-stacked 0.10,0.14,0.20   # room for a grab under the left hand

Each pose is x,y,z (m), pitch, yaw (deg) of a TCP (motions.HandPose). Both hands move there from
the scenario's start in --steps straight-line steps (as a Segment does), one IK solve per step
seeded from the last; per step it prints the TCP error, the largest joint jump (a jump above
~0.6 rad is more than the joints do in a 5 Hz control step: the IK changed branch), the smallest
distance between any left and any right wrist/forearm/gripper link, the smallest distance from
those links to the table, and ``robot.gripper_clearance_m`` (the expert's 3 cm rule).
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pybullet as p

from knotlab import robot as rb
from knotlab.messages import TrialSpec
from knotlab.policy import motions as mo
from knotlab.sim.scenario import SceneGeometry, initial_posture
from knotlab.sim.world import World


def pose(text: str) -> mo.HandPose:
    x, y, z, pitch, yaw = (float(v) for v in text.split(","))
    return mo.HandPose((x, y, z), math.radians(pitch), math.radians(yaw))


class Probe:
    """A World whose robot is posed kinematically (no physics step) to read link distances."""

    def __init__(self) -> None:
        self.world = World()
        self.world.reset(TrialSpec("reach-probe", knot="overhand", pattern=1, randomise=False), settle=False)
        idx = self.world.index
        keep = ("wrist", "forearm", "gripper", "finger")
        self.links = {
            s: [
                i
                for n, i in idx.items()
                if n.startswith(s) and any(k in n for k in keep) and "joint" not in n
            ]
            for s in rb.SIDES
        }

    def set_q(self, q: np.ndarray) -> None:
        w, cid = self.world, self.world.client
        for side in rb.SIDES:
            for name, t in zip(rb.urdf_arm_joint_names(side), q[rb.arm_slice(side)], strict=True):
                p.resetJointState(w.robot, w.index[name], float(t), physicsClientId=cid)
            fingers = rb.finger_positions_m(q[rb.gripper_index(side)])
            for name, t in zip(rb.finger_joint_names(side), fingers, strict=True):
                p.resetJointState(w.robot, w.index[name], float(t), physicsClientId=cid)
        p.performCollisionDetection(physicsClientId=cid)

    def distances(self, q: np.ndarray) -> tuple[float, float]:
        """(smallest left-right link distance, smallest link-table distance), m; < 0 = overlap."""
        self.set_q(q)
        w, cid = self.world, self.world.client
        arms, table = 0.2, 0.2
        for a in self.links["left"]:
            for b in self.links["right"]:
                for c in p.getClosestPoints(w.robot, w.robot, 0.2, a, b, physicsClientId=cid):
                    arms = min(arms, c[8])
        for side in rb.SIDES:
            for a in self.links[side]:
                for c in p.getClosestPoints(w.robot, w.table, 0.2, a, -1, physicsClientId=cid):
                    table = min(table, c[8])
        return arms, table


def walk(left: mo.HandPose, right: mo.HandPose, steps: int, opening_m: float = 0.034):
    """Both hands from the scenario's start to ``left``/``right`` in straight lines, one IK solve a
    step seeded from the last (as a Segment does): yields (step, posture, largest joint jump rad,
    TCP errors m of the left and right hand) for steps 0..``steps``."""
    q = initial_posture(SceneGeometry()).copy()
    for k in range(steps + 1):
        f = k / steps
        lp = mo._lerp_pose(mo.START["left"], left, f)
        rp = mo._lerp_pose(mo.START["right"], right, f)
        qn = mo.solve(lp, rp, opening_m, opening_m, q)
        jump = float(np.max(np.abs(qn - q)))
        q = qn
        err = [
            float(np.linalg.norm(rb.fk(s, q[rb.arm_slice(s)], "tcp")[:3, 3] - np.array(hp.pos)))
            for s, hp in (("left", lp), ("right", rp))
        ]
        yield k, q, jump, err


def final_distances(
    probe: Probe, left: mo.HandPose, right: mo.HandPose, steps: int = 6
) -> tuple[bool, float, float, float]:
    """Move both hands from the start to ``left``/``right``; (reached without an IK branch jump,
    arms distance, table distance, gripper clearance) at the end."""
    path = list(walk(left, right, steps))
    _, q, _, err = path[-1]
    smooth = all(jump <= 0.8 for _, _, jump, _ in path) and max(err) < 0.003
    arms, table = probe.distances(q)
    return smooth, arms, table, rb.gripper_clearance_m(q)


def scan_stacked(probe: Probe, below_m: list[float]) -> None:
    """The right gripper grabbing a rope hanging from the left hand's finger base, ``below_m`` under
    it: the pose pairs with the most room (min of arms, gripper clearance, table - 1 cm)."""
    import itertools

    rows = []
    for xl, yl, zl in itertools.product((0.45, 0.50, 0.55), (-0.05, 0.0, 0.05, 0.10), (0.96, 1.00, 1.05)):
        left = mo.HandPose((xl, yl, zl), math.radians(30.0))
        hang = np.array([xl, yl + 0.02, zl]) - mo.approach_vector(left.pitch_rad) * 0.02
        for dz, pitch, yaw in itertools.product(below_m, (0, 15, 30), (0, 30, 60)):
            grab = hang - np.array([0.0, 0.0, dz])
            right = mo.HandPose(tuple(float(v) for v in grab), math.radians(pitch), math.radians(yaw))  # type: ignore[arg-type]
            ok, arms, table, clearance = final_distances(probe, left, right)
            if ok:
                rows.append(
                    (min(arms, clearance, table - 0.01), arms, table, clearance, xl, yl, zl, dz, pitch, yaw)
                )
    rows.sort(reverse=True)
    print("room_m  arms_m  table_m  clearance_m  left_x  left_y  left_z  below_m  right_pitch  right_yaw")
    for r in rows[:12]:
        print("  ".join(f"{v:6.3f}" if i < 8 else f"{v:5.0f}" for i, v in enumerate(r)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--scan-stacked",
        metavar="BELOW",
        help="instead: scan pose pairs for the right grabbing a rope hanging BELOW m (comma list) under the left hand",
    )
    ap.add_argument("--left", type=pose, default=mo.START["left"])
    ap.add_argument("--right", type=pose, default=mo.START["right"])
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--opening", type=float, default=0.034, help="both grippers' opening (m)")
    args = ap.parse_args()
    probe = Probe()
    if args.scan_stacked:
        scan_stacked(probe, [float(v) for v in args.scan_stacked.split(",")])
        probe.world.close()
        return
    q = initial_posture(SceneGeometry()).copy()
    print("step  left_err  right_err  max_jump_rad  arms_m  table_m  gripper_clearance_m")
    for k, q, jump, err in walk(args.left, args.right, args.steps, args.opening):
        arms, table = probe.distances(q)
        print(
            f"{k:4d}  {err[0]:8.4f}  {err[1]:9.4f}  {jump:12.2f}  {arms:6.3f}  {table:7.3f}  "
            f"{rb.gripper_clearance_m(q):8.3f}"
        )
    probe.world.close()


if __name__ == "__main__":
    main()
