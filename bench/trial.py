"""A knot trial's time on one core: the world's reset (build and settle), the control steps, the judge.

    .venv/bin/python bench/trial.py [--knot overhand bowknot] [--policy expert handcrafted] [--seeds 20040 20041] [--pattern 1]

Runs whole trials of each knot (`knotlab.inproc.run_trial`, the shipped procedure, the world's judge)
one after another in this one process, and times the world's three parts around them: `reset`
(the scene built and its 1.5 s of settling), every `step` (one 0.2 s control period: 48 physics
steps of the rope), and `judge` (the hands open, the rope settles, is read, tugged and read
again). Issue 11 asks for at most 40 s of wall time per trial on one core; run it on a quiet
machine (another process on the same cores inflates every number). Development seeds only.
Writes bench/results/trial.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from knotlab.inproc import run_trial
from knotlab.machine import describe_machine
from knotlab.messages import TrialSpec
from knotlab.policy.expert import ExpertPolicy
from knotlab.policy.handcrafted import HandcraftedPolicy
from knotlab.sim.world import World

HERE = Path(__file__).resolve().parent
LIMIT_S = 40.0  # issue 11: a trial's wall time on one core


class _TimedWorld:
    """The world with its reset, step and judge timed (everything else passes through)."""

    def __init__(self, world: World):
        self._world = world
        self.times = {"reset": 0.0, "steps": 0.0, "judge": 0.0}

    def __getattr__(self, name):
        attr = getattr(self._world, name)
        key = {"reset": "reset", "step": "steps", "judge": "judge"}.get(name)
        if key is None:
            return attr

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                self.times[key] += time.perf_counter() - t0

        return timed


def one_trial(world: World, knot: str, policy_name: str, seed: int, pattern: int) -> dict:
    policy = ExpertPolicy() if policy_name == "expert" else HandcraftedPolicy()
    timed = _TimedWorld(world)
    spec = TrialSpec(
        f"bench-{policy_name}-{knot}-{seed}",
        knot=knot,
        pattern=pattern if knot == "overhand" else None,
        seed=seed,
    )
    wall0, cpu0 = time.perf_counter(), time.process_time()
    result = run_trial(timed, policy, spec)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    row = {
        "policy": policy_name,
        "knot": knot,
        "seed": seed,
        "pattern": spec.pattern,
        "rope_links": world.rope.params.links if world.rope is not None else None,
        "knot_found": result.knot_found,
        "control_steps": result.steps,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        **{f"{k}_s": round(v, 2) for k, v in timed.times.items()},
    }
    row["per_step_s"] = round(timed.times["steps"] / max(1, result.steps), 3)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--knot", nargs="+", default=["overhand", "bowknot"], choices=["overhand", "bowknot"])
    parser.add_argument(
        "--policy", nargs="+", default=["expert", "handcrafted"], choices=["expert", "handcrafted"]
    )
    parser.add_argument(
        "--seeds", nargs="+", type=int, default=[20040, 20041], help="development seeds (>= 20000)"
    )
    parser.add_argument("--pattern", type=int, default=1, choices=[1, 2, 3], help="the overhand's")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "trial.json")
    args = parser.parse_args()
    if any(s < 20000 for s in args.seeds):
        parser.error(f"--seeds: development seeds are >= 20000 (got {args.seeds})")
    world = World()
    rows = []
    try:
        for knot in args.knot:
            for name in args.policy:
                for seed in args.seeds:
                    rows.append(one_trial(world, knot, name, seed, args.pattern))
                    r = rows[-1]
                    print(
                        f"{name} {knot} seed {seed}: {r['wall_s']:.1f} s wall ({r['cpu_s']:.1f} s CPU), "
                        f"{r['control_steps']} control steps ({r['per_step_s']:.2f} s each), reset "
                        f"{r['reset_s']:.1f} s, judge {r['judge_s']:.1f} s, found {r['knot_found']}",
                        flush=True,
                    )
    finally:
        world.close()
    summary = {
        f"{name} {knot}": {
            "median_wall_s": statistics.median(
                r["wall_s"] for r in rows if r["policy"] == name and r["knot"] == knot
            ),
            "max_wall_s": max(r["wall_s"] for r in rows if r["policy"] == name and r["knot"] == knot),
        }
        for knot in args.knot
        for name in args.policy
    }
    out = {"machine": describe_machine(), "limit_s": LIMIT_S, "trials": rows, "summary": summary}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    for name, s in summary.items():
        verdict = "within" if s["max_wall_s"] <= LIMIT_S else "OVER"
        print(
            f"{name}: median {s['median_wall_s']:.1f} s, max {s['max_wall_s']:.1f} s a trial ({verdict} the {LIMIT_S:.0f} s)"
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
