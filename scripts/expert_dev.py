"""Measure the scripted knotting policies with the world's judge, one trial at a time.

    python scripts/expert_dev.py --knot overhand --pattern 1 --seeds 20000-20004
    python scripts/expert_dev.py --policy handcrafted --nominal
    python scripts/expert_dev.py --knot overhand --seeds 100-119 --rope white   # evaluation seeds
    python scripts/expert_dev.py --knot overhand --seeds 20009,20011 --trace    # where a knot is lost
    python scripts/expert_dev.py --knot overhand --pattern 1 --no-action2-grasp # session 8's procedure

Prints one key=value line per trial (judge's verdict, reason, wall time, the expert's own log and
closest approach of the hands) and a table at the end. ``--trace`` adds the rope's knot type read at
every control step of actions 1-3 (one letter a step: t trefoil, u unknot, ...) and the judge's
three readings (held, freed before the tug, after it): where a knot is made and where it is lost. Develop on seeds >= 20000; 100-119 are
the evaluation seeds.
"""

from __future__ import annotations

import argparse
import time

from knotlab import robot as rb
from knotlab.inproc import run_trial
from knotlab.messages import TrialSpec
from knotlab.policy.expert import ExpertPolicy
from knotlab.policy.handcrafted import HandcraftedPolicy
from knotlab.sim.world import World


def seed_range(text: str) -> list[int]:
    """'100-119' or '5' or '1,4,9' -> seeds."""
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


class Recording:
    """Wraps a policy and keeps its commands (for the hands' closest approach); with ``world``, also
    the rope's knot type at each control step of actions 1-3 (``trace``)."""

    def __init__(self, policy, world=None):
        self.policy, self.commands, self.world = policy, [], world
        self.privileged, self.name = policy.privileged, policy.name
        self.trace, self._phase, self._seed = "", "", 0

    def reset(self, spec):
        self.commands, self.trace, self._phase, self._seed = [], "", "", spec.seed
        self.policy.reset(spec)

    def observe_state(self, state):
        self.policy.observe_state(state)

    def act(self, obs):
        cmd = self.policy.act(obs)
        self.commands.append(cmd)
        self._phase = cmd.phase or self._phase
        if self.world is not None and self._phase in ("action1", "action2", "action3") and not cmd.done:
            from knotlab.topology import analyse

            self.trace += analyse(self.world.rope.centreline(), projections=9, seed=self._seed).knot[0]
        return cmd

    def hidden_state(self):
        return None

    @property
    def model_id(self):
        return self.policy.model_id


def snapshots(args: argparse.Namespace) -> None:
    """One expert trial (nominal, or ``--snap-seed``), with the camera, an overview and a close-up of
    the left hand saved when each phase begins, and the rope after the judge's tug at the end."""
    from pathlib import Path

    from PIL import Image

    from knotlab.messages import Command

    out = Path(args.snapshots)
    out.mkdir(parents=True, exist_ok=True)
    world, policy = World(), ExpertPolicy(action2_grasp=args.action2_grasp)
    seeded = args.snap_seed is not None
    spec = TrialSpec(
        "snap",
        knot=args.knot,
        pattern=args.pattern if args.knot == "overhand" else None,
        seed=args.snap_seed if seeded else 0,
        randomise=seeded,
    )
    obs = world.reset(spec)
    policy.reset(spec)
    tiles = []

    def close_up() -> Image.Image:
        tcp = rb.fk("left", obs.joints[rb.arm_slice("left")], "tcp")[:3, 3]
        target = (float(tcp[0]), float(tcp[1]) - 0.02, float(tcp[2]) - 0.06)
        return Image.fromarray(
            world.overview_image(240, 240, yaw_deg=0, pitch_deg=-15, distance_m=0.32, target=target)
        )

    closing_seen = False
    while True:
        policy.observe_state(world.privileged_state())
        cmd: Command = policy.act(obs)
        seg = policy.player.segment if policy.player else None
        # besides each phase's first step: the moment the right hand's close on the hanging strand
        # begins (the sensor has seen it), action 2's grasp
        closing = seg is not None and seg.label == "right_close" and not closing_seen
        closing_seen = closing_seen or closing
        if cmd.phase or cmd.done or closing:
            cam = Image.fromarray(obs.image).resize((240, 240), Image.NEAREST)
            ov = Image.fromarray(world.overview_image(320, 240))
            tiles.append(
                (cmd.phase or ("end" if cmd.done else "grasp"), cam, ov.crop((40, 0, 280, 240)), close_up())
            )
        if cmd.done:
            break
        obs = world.step(cmd)
    result = world.judge()
    judged = Image.fromarray(world.overview_image(320, 240, yaw_deg=0, pitch_deg=-20, distance_m=0.7))
    tiles.append(
        (
            "judged",
            Image.new("RGB", (240, 240), "white"),
            judged.crop((40, 0, 280, 240)),
            Image.new("RGB", (240, 240), "white"),
        )
    )
    sheet = Image.new("RGB", (240 * len(tiles), 720), "white")
    for i, (_, cam, ov, near) in enumerate(tiles):
        sheet.paste(cam, (240 * i, 0))
        sheet.paste(ov, (240 * i, 240))
        sheet.paste(near, (240 * i, 480))
    name = out / f"motions_{args.knot}{'' if args.action2_grasp else '_no_action2_grasp'}.png"
    sheet.save(name)
    print(f"saved={name} phases={[t[0] for t in tiles]} judge={result.knot_found} success={result.success}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", choices=("expert", "handcrafted"), default="expert")
    ap.add_argument("--knot", choices=("overhand", "bowknot"), default="overhand")
    ap.add_argument("--pattern", type=int, choices=(1, 2, 3), default=None)
    ap.add_argument("--rope", choices=("red-blue", "white"), default="red-blue")
    ap.add_argument("--seeds", default="20000-20004", help="e.g. 20000-20009 (dev) or 100-119 (evaluation)")
    ap.add_argument("--nominal", action="store_true", help="the nominal state (randomise=False), one trial")
    ap.add_argument(
        "--trace",
        action="store_true",
        help="the knot read at each step of actions 1-3 and at the judge's readings",
    )
    ap.add_argument(
        "--no-action2-grasp",
        dest="action2_grasp",
        action="store_false",
        help="session 8's overhand: the right holds its rope throughout, no grasp in action 2",
    )
    ap.add_argument(
        "--snapshots", metavar="DIR", help="save camera + overview at each phase's start as DIR/motions_*.png"
    )
    ap.add_argument(
        "--snap-seed", type=int, default=None, help="with --snapshots: this seed (default: nominal)"
    )
    args = ap.parse_args()
    if args.snapshots:
        snapshots(args)
        return
    pattern = args.pattern if args.knot == "overhand" else None
    seeds = [0] if args.nominal else seed_range(args.seeds)
    world = World()
    policy = Recording(
        ExpertPolicy(action2_grasp=args.action2_grasp) if args.policy == "expert" else HandcraftedPolicy(),
        world if args.trace else None,
    )
    wins, rows = 0, []
    for seed in seeds:
        spec = TrialSpec(
            f"t{seed}", knot=args.knot, pattern=pattern, rope=args.rope, seed=seed, randomise=not args.nominal
        )
        t0 = time.perf_counter()
        result = run_trial(world, policy, spec)
        wall = time.perf_counter() - t0
        clearance = min(rb.gripper_clearance_m(c.targets) for c in policy.commands)
        wins += int(result.success)
        log = "; ".join(getattr(policy.policy, "log", []))
        if args.trace:
            inv = result.invariants or {}
            readings = [(inv.get(k) or {}).get("knot", "-") for k in ("held", "before_tug", "after_tug")]
            log += f" | trace={policy.trace} held={readings[0]} freed={readings[1]} tugged={readings[2]}"
        print(
            f"trial=t{seed} policy={args.policy} knot={args.knot} pattern={pattern} rope={args.rope} "
            f"success={result.success} found={result.knot_found} steps={result.steps} wall_s={wall:.1f} "
            f"min_clearance_m={clearance:.3f} reason={result.reason!r} log={log!r}",
            flush=True,
        )
        rows.append((seed, result.success, result.knot_found, result.steps, wall))
    print("\n| seed | success | knot | steps | wall s |\n| --- | --- | --- | --- | --- |")
    for seed, ok, found, steps, wall in rows:
        print(f"| {seed} | {ok} | {found} | {steps} | {wall:.1f} |")
    print(f"\n{args.policy} {args.knot} pattern={pattern} rope={args.rope}: {wins}/{len(rows)} knotted")


if __name__ == "__main__":
    main()
