"""The world's speed: real-time factor in lockstep, camera render time, judge time.

    .venv/bin/python bench/sim.py [--steps 100] [--seed 0] [--physics cone_friction=false ...] [--no-old]

Full scene (robot with self-collision, rope tied to the box and wound round both hands, camera at
5 Hz), both arms moving (shoulders swinging out and back, which tensions the rope between the box
and the hands). Runs the shipped rope and then, in the same process, the old one (torque bending,
Bullet's single non-contact solver pass) and reports both real-time factors and their ratio.
One process, one core. Writes bench/results/sim.json.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import tempfile
import time
from pathlib import Path

import numpy as np
import pybullet as p

from knotlab import robot as rb
from knotlab.machine import describe_machine
from knotlab.messages import Command, TrialSpec
from knotlab.sim.physics import PhysicsSettings
from knotlab.sim.world import World, WorldConfig

HERE = Path(__file__).resolve().parent


def engine_profile(world: World, obs, q0: np.ndarray, steps: int) -> dict:
    """pybullet's own timing log (STATE_LOGGING_PROFILE_TIMINGS) over ``steps`` more control steps:
    where one stepSimulation() call's time goes, without our Python around it."""
    with tempfile.TemporaryDirectory() as tmp:
        stem = str(Path(tmp) / "timings")
        log = p.startStateLogging(p.STATE_LOGGING_PROFILE_TIMINGS, stem, physicsClientId=world.client)
        for k in range(steps):
            q = q0.copy()
            q[rb.LEFT_ARM.start] += 0.1 * k
            obs = world.step(Command("bench", obs.step, q))
        p.stopStateLogging(log, physicsClientId=world.client)
        events = [e for f in Path(tmp).glob("timings*") for e in json.loads(f.read_text())["traceEvents"]]
    total: dict[str, float] = {}
    calls: dict[str, int] = {}
    begun: dict[str, float] = {}
    for e in events:  # names carry a running counter: "solveGroup123"
        if e["ph"] == "B":
            begun[e["name"]] = e["ts"]
        elif e["ph"] == "E" and e["name"] in begun:
            name = re.sub(r"\d+$", "", e["name"])
            total[name] = total.get(name, 0.0) + (e["ts"] - begun.pop(e["name"])) / 1e3  # us -> ms
            calls[name] = calls.get(name, 0) + 1
    step_ms = total["CMD_STEP_FORWARD_SIMULATION"] / calls["CMD_STEP_FORWARD_SIMULATION"]
    substeps = calls["internalSingleStepSimulation"]
    return {
        "stepsimulation_ms": round(step_ms, 3),
        "engine_only_real_time_factor": round(world.config.physics.time_step_s * 1e3 / step_ms, 2),
        "solver_ms_per_substep": round(total["solveGroup"] / substeps, 3),
        "collision_ms_per_substep": round(total["performDiscreteCollisionDetection"] / substeps, 3),
        "substeps_logged": substeps,
    }


# The rope model of sessions 1-3: explicit bending torques, Bullet's single non-contact pass.
OLD_MODEL = {"rope": {"bending": "torque", "links": 80}, "physics": ["non_contact_inner_iterations=1"]}


def measure(physics: PhysicsSettings, rope_params: dict, steps: int, seed: int) -> dict:
    """One full-scene run: real-time factor, reset, camera, judge and the engine's own timings."""
    world = World(WorldConfig(physics=physics))
    t0 = time.perf_counter()
    obs = world.reset(TrialSpec("bench", knot="overhand", pattern=1, seed=seed, rope_params=rope_params))
    reset_s = time.perf_counter() - t0
    q0 = obs.joints.copy()
    t0 = time.perf_counter()
    for k in range(steps):
        q = q0.copy()
        swing = 0.25 * math.sin(2 * math.pi * k / 25)  # 5 s period
        q[rb.LEFT_ARM.start] += swing
        q[rb.RIGHT_ARM.start] -= swing
        obs = world.step(Command("bench", obs.step, q))
    wall = time.perf_counter() - t0
    sim_s = steps / 5.0
    engine = engine_profile(world, obs, q0, steps=5)
    renders = []
    for _ in range(50):
        t = time.perf_counter()
        world.camera.render(world.variation.lighting, world._noise_rng)
        renders.append(time.perf_counter() - t)
    rope_ms = []
    for _ in range(200):
        t = time.perf_counter()
        world.rope.before_step()
        rope_ms.append((time.perf_counter() - t) * 1e3)
    t0 = time.perf_counter()
    world.judge()
    judge_s = time.perf_counter() - t0
    out = {
        "sim_s": sim_s,
        "wall_s": round(wall, 3),
        "real_time_factor": round(sim_s / wall, 2),
        "physics": world.config.physics.as_dict(),
        "rope_bending": world.rope.params.bending,
        "rope_links": world.rope.params.links,
        "reset_s": round(reset_s, 3),
        "rope_before_step_ms_p50": round(float(np.median(rope_ms)), 3),
        "camera_render_ms_p50": round(float(np.median(renders)) * 1e3, 2),
        "judge_s": round(judge_s, 3),
        "engine": engine,
    }
    world.close()
    return out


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
    parser.add_argument(
        "--no-old", action="store_true", help="skip the old rope model (torque bending, one inner pass)"
    )
    args = parser.parse_args()
    try:
        physics = PhysicsSettings().overridden(args.physics)
        old_physics = physics.overridden(OLD_MODEL["physics"])
    except ValueError as exc:
        parser.error(str(exc))

    new = measure(physics, {}, args.steps, args.seed)
    old = None if args.no_old else measure(old_physics, OLD_MODEL["rope"], args.steps, args.seed)
    result = {
        "bench": "sim",
        "what": "full scene in lockstep, both arms moving, camera at 5 Hz; the shipped rope and the old one",
        "steps": args.steps,
        **new,
        "old_model": old,
        "new_over_old": round(new["real_time_factor"] / old["real_time_factor"], 2) if old else None,
        "machine": describe_machine(),
        "date": time.strftime("%Y-%m-%d"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    for name, r in (("new", new), ("old", old)):
        if r is None:
            continue
        engine = r["engine"]
        print(
            f"sim ({name} rope, {r['rope_bending']} bending): {r['real_time_factor']}x real time "
            f"({r['sim_s']:.0f} s sim in {r['wall_s']:.1f} s), rope before_step {r['rope_before_step_ms_p50']} ms, "
            f"camera {r['camera_render_ms_p50']} ms/frame, judge {r['judge_s']} s, reset {r['reset_s']} s; "
            f"engine alone {engine['stepsimulation_ms']} ms per 1/240 s step ({engine['engine_only_real_time_factor']}x: "
            f"per substep solver {engine['solver_ms_per_substep']} ms, collision {engine['collision_ms_per_substep']} ms)"
        )
    if old:
        print(f"sim: new rope / old rope real-time factor = {result['new_over_old']}")


if __name__ == "__main__":
    main()
