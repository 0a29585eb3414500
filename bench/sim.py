"""The world's speed: real-time factor in lockstep, camera render time, judge time.

    .venv/bin/python bench/sim.py [--steps 100] [--seed 0] [--physics cone_friction=false ...]

Full scene (robot with self-collision, rope tied to the box and wound round both hands, camera at
5 Hz), both arms moving (shoulders swinging out and back, which tensions the rope between the box
and the hands). One process, one core. Writes bench/results/sim.json.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from knotlab import robot as rb
from knotlab.machine import describe_machine
from knotlab.messages import Command, TrialSpec
from knotlab.sim.physics import PhysicsSettings
from knotlab.sim.world import World, WorldConfig

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=100, help="control steps at 5 Hz")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "sim.json")
    parser.add_argument(
        "--physics",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="compare settings: e.g. cone_friction=false constraint_erp=0.2 (PhysicsSettings fields)",
    )
    args = parser.parse_args()
    try:
        physics = PhysicsSettings().overridden(args.physics)
    except ValueError as exc:
        parser.error(str(exc))

    world = World(WorldConfig(physics=physics))
    t0 = time.perf_counter()
    obs = world.reset(TrialSpec("bench", knot="overhand", pattern=1, seed=args.seed))
    reset_s = time.perf_counter() - t0
    q0 = obs.joints.copy()
    t0 = time.perf_counter()
    for k in range(args.steps):
        q = q0.copy()
        swing = 0.25 * math.sin(2 * math.pi * k / 25)  # 5 s period
        q[rb.LEFT_ARM.start] += swing
        q[rb.RIGHT_ARM.start] -= swing
        obs = world.step(Command("bench", obs.step, q))
    wall = time.perf_counter() - t0
    sim_s = args.steps / 5.0
    renders = []
    for _ in range(50):
        t = time.perf_counter()
        world.camera.render(world.variation.lighting, world._noise_rng)
        renders.append(time.perf_counter() - t)
    t0 = time.perf_counter()
    world.judge()
    judge_s = time.perf_counter() - t0
    result = {
        "bench": "sim",
        "what": "full scene in lockstep, both arms moving, camera at 5 Hz",
        "steps": args.steps,
        "sim_s": sim_s,
        "wall_s": round(wall, 3),
        "real_time_factor": round(sim_s / wall, 2),
        "physics": world.config.physics.as_dict(),
        "rope_links": world.rope.params.links,
        "reset_s": round(reset_s, 3),
        "camera_render_ms_p50": round(float(np.median(renders)) * 1e3, 2),
        "judge_s": round(judge_s, 3),
        "machine": describe_machine(),
        "date": time.strftime("%Y-%m-%d"),
    }
    world.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"sim: {result['real_time_factor']}x real time ({sim_s:.0f} s sim in {wall:.1f} s), "
        f"camera {result['camera_render_ms_p50']} ms/frame, judge {result['judge_s']} s, reset {result['reset_s']} s"
    )


if __name__ == "__main__":
    main()
