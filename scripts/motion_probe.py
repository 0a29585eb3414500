"""Try a two-hand knotting plan on the real World, segment by segment, and see what the rope does.

    python scripts/motion_probe.py stacked --rope-length 1.6
    python scripts/motion_probe.py stacked --left 0.50,0.0,1.05,30,0 --grab-below 0.20 --right-yaw 60
    python scripts/motion_probe.py stacked --left 0.52,0.0,1.0,45,-45 --grab-below 0.14 --right-yaw 60 \\
        --right-pitch 20 --cross-steps 24 --settle-steps 60 --aim --stop-after-close
    python scripts/motion_probe.py pick-lying --rope-length 1.6 --link 72
    python scripts/motion_probe.py lift-across --rope-length 1.6 --link 10

A development tool, not a policy: it drives ``World`` directly with ``motions.SegmentPlayer``
(straight Cartesian moves, one IK solve per 5 Hz control step) and prints, after each segment, the
knot the rope's centreline reads as (``knotlab.topology.analyse``), which hands' fingers touch the
rope (``on=LR``), the commanded grippers' clearance, both TCPs and the grasp events; at the end the
world's judge. ``--out PNG`` writes a strip of two overview pictures per segment. Develop on seeds
>= 20000 (20000 = the nominal state); 100-119 are evaluation seeds.

Plans (docs/motions.md, fourth round, says what each measured):
  stacked      the left hand carries its turn to the middle and up; the right gripper goes behind
               the left tail hanging below it, creeps forward on the proximity sensor, closes,
               and sheds its own turn (fingers down, hand back and out) while the hands part.
  pick-lying   the left hand lets its turn go and takes the right tail where it lies on the table
               (top-down), lifts it in front of the right fingertips; the right takes the hanging
               part on proximity and sheds its turn.
  lift-across  the right hand lets its turn go, takes the left tail top-down and lays it across the
               left fingertips; the left takes it between its pads and sheds its turn.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from knotlab import robot as rb
from knotlab import topology
from knotlab.messages import Command, TrialSpec
from knotlab.policy import motions as mo
from knotlab.policy.motions import HandPose, Segment
from knotlab.sim.physics import PhysicsSettings
from knotlab.sim.world import World, WorldConfig

OPEN_M, HOOK_M, RELEASE_M = mo.OPEN_M, mo.HOOK_M, mo.RELEASE_M
TOP_DOWN_RAD = math.radians(-85.0)  # -90 is a wrist singularity: the seeded IK flips there


def pose(text: str) -> HandPose:
    """'x,y,z,pitch,yaw[,roll]' (m, deg) -> HandPose."""
    v = [float(t) for t in text.split(",")]
    if len(v) not in (5, 6):
        raise argparse.ArgumentTypeError(f"pose {text!r}: want x,y,z,pitch,yaw[,roll]")
    v += [0.0] * (6 - len(v))
    return HandPose((v[0], v[1], v[2]), math.radians(v[3]), math.radians(v[4]), math.radians(v[5]))


class Probe:
    """A World and a SegmentPlayer, with a printed line (and two pictures) per segment."""

    def __init__(self, spec: TrialSpec, pictures: bool, config: WorldConfig | None = None) -> None:
        self.world = World(config)
        self.obs = self.world.reset(spec)
        self.player = mo.SegmentPlayer(self.obs.joints, mo.START["left"], mo.START["right"], (HOOK_M, HOOK_M))
        self.pictures = pictures
        self.frames: list[np.ndarray] = []
        self.min_clearance_m = float("inf")
        self.t0 = time.perf_counter()
        self.report("start")

    @property
    def left(self) -> HandPose:
        return self.player.left

    @property
    def right(self) -> HandPose:
        return self.player.right

    def links(self) -> np.ndarray:
        return self.world.rope.link_positions()

    def play(
        self,
        label: str,
        left: HandPose,
        right: HandPose,
        left_open: float,
        right_open: float,
        steps: int,
        quiet: bool = False,
    ) -> None:
        self.player.start(Segment("probe", left, right, left_open, right_open, steps, label))
        while self.player.busy:
            q = self.player.next_q()
            self.min_clearance_m = min(self.min_clearance_m, rb.gripper_clearance_m(q))
            self.obs = self.world.step(Command(self.obs.trial_id, self.obs.step, q))
        if not quiet:
            self.report(label)

    def creep(self, step_m: float = mo.PROXIMITY_STEP_M, max_m: float = mo.PROXIMITY_MAX_M) -> float:
        """Action 2's closed loop: the right hand creeps along its approach until the sensor sees rope."""
        a, moved = self.right.approach(), 0.0
        while self.obs.proximity <= 0.0 and moved < max_m:
            self.play(
                "creep", self.left, self.right.moved(*(a * step_m)), *self.player.opening, 1, quiet=True
            )
            moved += step_m
        print(f"  creep {moved * 1000:.0f} mm, proximity {self.obs.proximity:.2f}")
        return moved

    def report(self, label: str) -> None:
        w = self.world
        events = [
            f"{e.kind}:{e.name}:{e.detail.get('side', '')}:{e.detail.get('link', '')}"
            for e in w.drain_events()
            if e.kind == "grasp"
        ]
        try:
            knot = topology.analyse(w.rope.centreline()).knot
        except topology.TopologyError as exc:
            knot = f"unreadable ({exc})"
        on = "".join(s[0].upper() if w._rope_on_fingers[s] else "-" for s in rb.SIDES)
        tcp = [
            np.round(rb.fk(s, self.obs.joints[rb.arm_slice(s)], "tcp")[:3, 3], 3).tolist() for s in rb.SIDES
        ]
        print(
            f"{label:12s} t={time.perf_counter() - self.t0:5.1f}s knot={knot:8s} on={on} "
            f"clearance={rb.gripper_clearance_m(self.obs.joints):6.3f} left={tcp[0]} right={tcp[1]} {' '.join(events)}"
        )
        if self.pictures:
            views = [
                w.overview_image(
                    320, 240, yaw_deg=y, pitch_deg=pt, distance_m=0.75, target=(0.48, -0.05, 0.85)
                )
                for y, pt in ((90, -15), (30, -30))
            ]
            self.frames.append(np.concatenate(views, 0))

    def save(self, path: str) -> None:
        from PIL import Image

        blank = np.full_like(self.frames[0], 255)
        rows = [
            np.concatenate(self.frames[i : i + 6] + [blank] * (6 - len(self.frames[i : i + 6])), 1)
            for i in range(0, len(self.frames), 6)
        ]
        Image.fromarray(np.concatenate(rows, 0)).save(path)
        print(f"wrote {path}")


def top_down_yaw(points: np.ndarray, i: int) -> float:
    """Yaw of a top-down grasp closing across the rope at link ``i`` (finger axis across the rope)."""
    d = points[min(i + 1, len(points) - 1)] - points[max(i - 1, 0)]
    return (math.atan2(d[1], d[0]) + math.pi / 2) % math.pi - math.pi / 2


def closures(pr: Probe) -> str:
    """The centreline's knot under the three closures of its open ends (they disagree while an end
    lies near the tangle; and even agreeing, cut the curve to see what a reading rests on)."""
    out = []
    for closure in topology.CLOSURES:
        try:
            out.append(f"{closure}={topology.analyse(pr.world.rope.centreline(), closure=closure).knot}")
        except topology.TopologyError:
            out.append(f"{closure}=unreadable")
    return " ".join(out)


def stacked(pr: Probe, a: argparse.Namespace) -> None:
    left = a.left
    pr.play("cross", left, mo.START["right"], HOOK_M, HOOK_M, a.cross_steps)
    pr.play("settle", left, mo.START["right"], HOOK_M, HOOK_M, a.settle_steps)
    pts = pr.links()
    # the tail: the links from the left end up to the one nearest the left TCP (its turn)
    turn = int(np.argmin(np.linalg.norm(pts[: len(pts) // 2] - np.array(left.pos), axis=1)))
    tail = [i for i in range(turn) if pts[i][2] < left.pos[2] - 0.05]
    if not tail:
        print("no left tail hangs below the left hand")
        return
    i = min(tail, key=lambda k: abs(pts[k][2] - (left.pos[2] - a.grab_below)))
    print(
        f"  left tail: links 0-{turn}, {len(tail)} of them 5 cm or more below the hand; grab link {i} at {np.round(pts[i], 3).tolist()}"
    )
    r = HandPose((0.0, 0.0, 0.0), math.radians(a.right_pitch), math.radians(a.right_yaw))
    ax = r.approach()
    tip = rb.GRIPPER.finger_length_m - 0.5 * rb.GRIPPER.pad_length_m
    if a.aim:
        # the privileged variant: straight at the link where it is now, then once more where it went
        def at(offset_m: float) -> HandPose:
            return HandPose(tuple(float(v) for v in pr.links()[i] - ax * offset_m), r.pitch_rad, r.yaw_rad)  # type: ignore[arg-type]

        pr.play("right_behind", left, at(0.08), HOOK_M, OPEN_M, 16)
        pr.play("right_in", left, at(0.01), HOOK_M, OPEN_M, 12)
        pr.play("right_reaim", left, at(0.01), HOOK_M, OPEN_M, 3)
    else:
        behind = HandPose(tuple(float(v) for v in pts[i] - ax * (tip + 0.035)), r.pitch_rad, r.yaw_rad)  # type: ignore[arg-type]
        pr.play("right_behind", left, behind, HOOK_M, OPEN_M, 8)
        pr.creep()
        pr.play("right_centre", left, pr.right.moved(*(ax * mo.CENTRE_ADVANCE_M)), HOOK_M, OPEN_M, 3)
    pr.play("right_close", left, pr.right, HOOK_M, mo.CLOSED_M, 4)
    print(f"  after the close: {closures(pr)}")
    if a.stop_after_close:
        return
    pr.play("shed_apart", a.left_end, a.shed, HOOK_M, mo.CLOSED_M, 10)
    pr.play("pull", a.left_end, a.shed.moved(dz=0.05), HOOK_M, mo.CLOSED_M, 4)


def pick_lying(pr: Probe, a: argparse.Namespace) -> None:
    right0 = mo.START["right"]
    pr.play("left_up", HandPose((0.45, 0.10, 1.00), math.radians(-60.0)), right0, HOOK_M, HOOK_M, 6)
    i = a.link
    g = pr.links()[i]
    yaw = top_down_yaw(pr.links(), i)
    pr.play("left_over", HandPose((g[0], g[1], 0.95), TOP_DOWN_RAD, yaw), right0, OPEN_M, HOOK_M, 6)
    g = pr.links()[i]
    pr.play("left_down", HandPose((g[0], g[1], 0.722), TOP_DOWN_RAD, yaw), right0, OPEN_M, HOOK_M, 6)
    pr.play("left_close", pr.left, right0, mo.CLOSED_M, HOOK_M, 3)
    right1 = right0.moved(dz=-0.01, pitch_rad=math.radians(10.0))
    lift = HandPose((0.53, -0.175, 1.02), TOP_DOWN_RAD, yaw)
    pr.play("lift", lift, right1, mo.CLOSED_M, HOOK_M, 8)
    pr.play("right_open", lift, right1, mo.CLOSED_M, OPEN_M, 4)
    pr.creep()
    pr.play(
        "right_centre",
        lift,
        pr.right.moved(*(pr.right.approach() * mo.CENTRE_ADVANCE_M)),
        mo.CLOSED_M,
        OPEN_M,
        3,
    )
    pr.play("right_close", lift, pr.right, mo.CLOSED_M, mo.CLOSED_M, 3)
    pr.play("left_release", lift.moved(dz=0.03), pr.right, RELEASE_M, mo.CLOSED_M, 2)
    pr.play("shed_apart", a.left_end, a.shed, RELEASE_M, mo.CLOSED_M, 8)
    pr.play("pull", a.left_end, a.shed.moved(dz=0.05), RELEASE_M, mo.CLOSED_M, 4)


def lift_across(pr: Probe, a: argparse.Namespace) -> None:
    left0 = mo.START["left"]
    i = a.link
    pts = pr.links()
    yaw = top_down_yaw(pts, i)
    pr.play("right_up", left0, HandPose((0.45, -0.10, 1.00), math.radians(-60.0)), HOOK_M, OPEN_M, 6)
    g = pr.links()[i]
    pr.play("right_over", left0, HandPose((g[0], g[1], 0.82), TOP_DOWN_RAD, yaw), HOOK_M, OPEN_M, 6)
    g = pr.links()[i]
    pr.play("right_down", left0, HandPose((g[0], g[1], 0.722), TOP_DOWN_RAD, yaw), HOOK_M, OPEN_M, 4)
    pr.play("right_close", left0, pr.right, HOOK_M, mo.CLOSED_M, 3)
    pr.play("right_lift", left0, pr.right.moved(dz=0.13), HOOK_M, mo.CLOSED_M, 3)
    pr.play("present", left0, HandPose((0.56, 0.10, 0.96), TOP_DOWN_RAD, 0.0), HOOK_M, mo.CLOSED_M, 8)
    pr.play("left_open", left0, pr.right, OPEN_M, mo.CLOSED_M, 3)
    pr.play("left_push", left0.moved(*(left0.approach() * 0.015)), pr.right, OPEN_M, mo.CLOSED_M, 3)
    pr.play("left_close", pr.left, pr.right, mo.CLOSED_M, mo.CLOSED_M, 3)
    pr.play("right_release", pr.left, pr.right.moved(dz=0.03), mo.CLOSED_M, RELEASE_M, 2)
    shed = HandPose((0.36, 0.25, 1.00), math.radians(-50.0))
    pr.play("shed", shed, HandPose((0.45, -0.30, 1.0), mo.START_PITCH_RAD), mo.CLOSED_M, RELEASE_M, 8)


PLANS = {"stacked": stacked, "pick-lying": pick_lying, "lift-across": lift_across}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("plan", choices=sorted(PLANS))
    ap.add_argument("--seed", type=int, default=20000, help="20000 = the nominal state (randomisation off)")
    ap.add_argument("--rope-length", type=float, default=1.6, help="m (the scenario's default rope is 1.2)")
    ap.add_argument(
        "--left",
        type=pose,
        default=pose("0.50,0.0,1.05,30,0"),
        help="stacked: where the left hand holds its tail",
    )
    ap.add_argument(
        "--grab-below",
        type=float,
        default=0.20,
        help="stacked: the right grabs this far below the left hand (m)",
    )
    ap.add_argument("--right-pitch", type=float, default=0.0, help="stacked: the right hand's pitch (deg)")
    ap.add_argument(
        "--cross-steps", type=int, default=10, help="stacked: control steps of the left hand's move"
    )
    ap.add_argument("--settle-steps", type=int, default=4, help="stacked: control steps held still after it")
    ap.add_argument(
        "--aim",
        action="store_true",
        help="stacked: aim at the link (privileged) instead of the proximity creep",
    )
    ap.add_argument(
        "--stop-after-close", action="store_true", help="stacked: judge right after the right hand closes"
    )
    ap.add_argument(
        "--hang-shift",
        type=float,
        default=0.0,
        help="nominal state with the rope moved this far toward the left hand (m)",
    )
    ap.add_argument("--right-yaw", type=float, default=60.0, help="stacked: the right hand's yaw (deg)")
    ap.add_argument(
        "--shed",
        type=pose,
        default=pose("0.40,-0.30,1.00,-60,0"),
        help="the right hand's pose after its shed",
    )
    ap.add_argument(
        "--left-end", type=pose, default=pose("0.40,0.30,1.05,30,0"), help="the left hand's pose at the end"
    )
    ap.add_argument(
        "--link", type=int, default=72, help="pick-lying / lift-across: the rope link picked up top-down"
    )
    ap.add_argument("--out", help="write the segment pictures to this PNG")
    ap.add_argument(
        "--physics",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="PhysicsSettings overrides, e.g. constraint_erp=0.2",
    )
    a = ap.parse_args()
    spec = TrialSpec(
        f"probe-{a.plan}", knot="overhand", pattern=1, seed=a.seed, randomise=a.seed != 20000,
        rope_params={"length_m": a.rope_length},
    )  # fmt: skip
    if a.hang_shift:
        import dataclasses

        import knotlab.sim.world as world_module

        # the nominal state with a longer left tail (a seed's draw moves it by +-2 cm)
        world_module.NOMINAL = dataclasses.replace(world_module.NOMINAL, hang_shift_m=a.hang_shift)
    try:
        physics = PhysicsSettings().overridden(a.physics)
    except ValueError as exc:
        ap.error(str(exc))
    pr = Probe(spec, pictures=bool(a.out), config=WorldConfig(physics=physics))
    PLANS[a.plan](pr, a)
    print(f"smallest commanded gripper clearance {pr.min_clearance_m:.3f} m")
    res = pr.world.judge()
    print(
        f"judge: success={res.success} knot={res.knot_found!r} reason={res.reason!r}, {time.perf_counter() - pr.t0:.1f} s wall"
    )
    if a.out:
        pr.save(a.out)
    pr.world.close()


if __name__ == "__main__":
    main()
