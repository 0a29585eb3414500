#!/usr/bin/env python
"""Measurements behind the rope model (docs/rope.md): speed, tug, grip, loop, hold, scene-hold.

Each subcommand builds ropes from `knotlab.sim.rope.prebuilt_curve`, runs a few seeds (a seed turns
the curve by a random rotation, so gravity meets the knot from another side) and prints one table.
Runs take seconds to minutes; they are not part of the test suite.

    python scripts/rope_experiments.py speed
    python scripts/rope_experiments.py tug --force 5 10 20
    python scripts/rope_experiments.py grip --seeds 10 --variant model plain limp
    python scripts/rope_experiments.py loop --stiffness 0 0.032
    python scripts/rope_experiments.py hold --seconds 20
    python scripts/rope_experiments.py scene-hold --seconds 5 --constraint-erp 0.2
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Iterable
from dataclasses import replace

import numpy as np
import pybullet as p

from knotlab import topology
from knotlab.sim.physics import PhysicsSettings, apply
from knotlab.sim.rope import (
    Rope,
    RopeParams,
    TugReport,
    dress_slipped_overhand,
    free_tail_links,
    hold,
    prebuilt_curve,
    tug,
)

LIFT_M = np.array([0.0, 0.0, 1.0])  # build in the air, 1 m up


def rotation(seed: int) -> np.ndarray:
    """Seed 0: identity; else a random rotation (Rodrigues, uniform angle about a random axis)."""
    if seed == 0:
        return np.eye(3)
    rng = np.random.default_rng(seed)
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    th = rng.uniform(0.0, 2.0 * np.pi)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(th) * k + (1.0 - np.cos(th)) * k @ k


def build(kind: str, params: RopeParams, settings: PhysicsSettings, seed: int):
    """New DIRECT client with `settings`, a rope on the seed-rotated prebuilt curve `kind`."""
    cid = p.connect(p.DIRECT)
    apply(cid, settings)
    curve = prebuilt_curve(kind)
    rope = Rope(cid, params, curve.points @ rotation(seed).T + LIFT_M)
    return cid, rope, curve


def knot(line: np.ndarray, apex: int | None = None) -> tuple[int, int, bool]:
    """(whole determinant, cut determinant, is_slip) of a centreline, cut at the link `apex` (default:
    the point farthest from the line between the ends); (-1, -1, False) if it touches."""
    try:
        s = topology.slip_knot_test(line, apex_index=apex)
    except topology.TopologyError:
        return -1, -1, False
    return s.whole.determinant, s.cut.determinant, s.is_slip


# --------------------------------------------------------------------------------------- variants


def stick_friction(rope: Rope, mu_s: float = 0.8, slip_m: float = 0.0015) -> None:
    """Experimental (measured, not kept): static friction as temporary constraints.

    Each step, every pair of touching strand links gets a point-to-point constraint at their contact,
    limited to mu_s * normal force; it is dropped when the contact ends or its pivots drift apart by
    `slip_m` (sliding), and re-made at the new contact.
    """
    cid = rope.client_id
    index = {b: i for i, b in enumerate(rope.body_ids)}
    sticks: dict[tuple[int, int], tuple[int, tuple, tuple]] = {}
    base = rope.before_step

    def world_point(body: int, local: tuple) -> np.ndarray:
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        return np.array(p.multiplyTransforms(pos, orn, local, [0, 0, 0, 1])[0])

    def local_point(body: int, world: np.ndarray) -> tuple:
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        inv = p.invertTransform(pos, orn)
        return p.multiplyTransforms(inv[0], inv[1], world.tolist(), [0, 0, 0, 1])[0]

    def before_step() -> None:
        base()
        seen: dict[tuple[int, int], tuple[float, np.ndarray]] = {}
        for c in p.getContactPoints(physicsClientId=cid):
            a, b = index.get(c[1]), index.get(c[2])
            if a is None or b is None or c[9] <= 0.0:
                continue
            key = (min(a, b), max(a, b))
            mid = 0.5 * (np.array(c[5]) + np.array(c[6]))
            seen[key] = (seen.get(key, (0.0, mid))[0] + c[9], mid)
        for key in [k for k in sticks if k not in seen]:
            p.removeConstraint(sticks.pop(key)[0], physicsClientId=cid)
        for key, (normal, mid) in seen.items():
            ba, bb = rope.body_ids[key[0]], rope.body_ids[key[1]]
            if key in sticks:
                c, la, lb = sticks[key]
                if np.linalg.norm(world_point(ba, la) - world_point(bb, lb)) <= slip_m:
                    p.changeConstraint(c, maxForce=mu_s * normal, physicsClientId=cid)
                    continue
                p.removeConstraint(c, physicsClientId=cid)
            la, lb = local_point(ba, mid), local_point(bb, mid)
            c = p.createConstraint(
                ba, -1, bb, -1, p.JOINT_POINT2POINT, [0, 0, 0], la, lb, physicsClientId=cid
            )
            p.changeConstraint(c, maxForce=mu_s * normal, physicsClientId=cid)
            sticks[key] = (c, la, lb)

    rope.before_step = before_step  # type: ignore[method-assign]


VARIANTS: dict[str, tuple[Callable[[RopeParams], RopeParams], Callable[[Rope], None] | None]] = {
    # the shipped model: bending released where strands press together
    "model": (lambda rp: replace(rp, bend_release_on_contact=True), None),
    # bending everywhere, also where strands press
    "plain": (lambda rp: replace(rp, bend_release_on_contact=False), None),
    # no bending stiffness at all (either bending model)
    "limp": (lambda rp: replace(rp, bend_stiffness_nm_per_rad=0.0, bend_yield_nm=0.0), None),
    # sessions 1-3: explicit bending torques, 80 links of 15 mm (--links 80)
    "torque": (lambda rp: replace(rp, bending="torque"), None),
    # the shipped model plus static-friction constraints
    "stick": (lambda rp: replace(rp, bend_release_on_contact=True), stick_friction),
    "plain+stick": (lambda rp: replace(rp, bend_release_on_contact=False), stick_friction),
}


# ------------------------------------------------------------------------------------ experiments


def params_from(args: argparse.Namespace, links: int, stiffness: float | None = None) -> RopeParams:
    base = RopeParams()
    spacing = base.length_m / links
    # Same continuum bending stiffness EI = k * spacing for any link count unless given.
    k = (
        stiffness
        if stiffness is not None
        else (args.stiffness_ei * 1e-4 / spacing if args.stiffness is None else args.stiffness)
    )
    return replace(
        base, links=links, mass_per_link_kg=args.mass, friction=args.friction, bend_stiffness_nm_per_rad=k
    )


def settings_from(args: argparse.Namespace, gravity: bool = True) -> PhysicsSettings:
    return PhysicsSettings(
        time_step_s=args.dt,
        substeps=args.substeps,
        solver_iterations=args.iterations,
        gravity_m_s2=(0.0, 0.0, -9.81) if gravity else (0.0, 0.0, 0.0),
        constraint_erp=args.constraint_erp,
    )


def cmd_speed(args: argparse.Namespace) -> None:
    print(
        "| links | k N·m/rad | iterations | substeps | tug steps/s | x real time | before_step us | "
        "stepSimulation us | contacts/step |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for links in args.links:
        for it in args.iteration_list:
            a = argparse.Namespace(**{**vars(args), "iterations": it})
            rp = params_from(a, links)
            cid, rope, _ = build("overhand", rp, settings_from(a), 0)
            rep = tug(cid, rope, args.force[0], 0.3, 1.5, hold_s=1.0, sample_every=10**9)
            n = 240
            t0 = time.perf_counter()
            for _ in range(n):
                rope.before_step()
            tb = (time.perf_counter() - t0) / n
            t0 = time.perf_counter()
            for _ in range(n):
                p.stepSimulation(physicsClientId=cid)
            ts = (time.perf_counter() - t0) / n
            contacts = len(p.getContactPoints(physicsClientId=cid))
            sps = rep.steps / rep.wall_s
            print(
                f"| {links} | {rp.bend_stiffness_nm_per_rad:.3f} | {it} | {args.substeps} | {sps:.0f} | "
                f"{sps * args.dt:.1f} | {tb * 1e6:.0f} | {ts * 1e6:.0f} | {contacts} |",
                flush=True,
            )
            p.disconnect(cid)


def cmd_tug(args: argparse.Namespace) -> None:
    print(
        f"overhand pulled apart at {args.speed} m/s for {args.duration} s, held 1 s; "
        f"dt {args.dt * 1e3:.2f} ms x {args.substeps} substeps, {args.iterations} iterations"
    )
    print(
        "| links | link g | force N | kept (det 3) | dets | max penetration mm | max joint gap mm | slack m |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for links in args.links:
        for force in args.force:
            rp = params_from(args, links)
            dets, pens, gaps, slacks = [], [], [], []
            for seed in range(args.seeds):
                cid, rope, _ = build("overhand", rp, settings_from(args), seed)
                rep = tug(cid, rope, force, args.speed, args.duration, hold_s=1.0, sample_every=1)
                dets.append(knot(rope.centreline())[0])
                pens.append(rep.max_penetration_m)
                gaps.append(rep.max_joint_gap_m)
                slacks.append(rep.slack_m)
                p.disconnect(cid)
            print(
                f"| {links} | {rp.mass_per_link_kg * 1e3:.0f} | {force:g} | {sum(d == 3 for d in dets)}/{len(dets)} | "
                f"{dets} | {max(pens) * 1e3:.1f} | {max(gaps) * 1e3:.1f} | "
                f"{' '.join(f'{s:.3f}' for s in slacks)} |",
                flush=True,
            )


def dressed(args: argparse.Namespace, rp: RopeParams, seed: int, install) -> tuple[int, Rope, int, bool]:
    """A fresh pre-tied slipped overhand, dressed (gravity on), then gravity off unless --gravity:
    (client, rope, apex link, still a slip knot after the dressing)."""
    cid, rope, curve = build("slipped-overhand", rp, settings_from(args), seed)
    if install is not None:
        install(rope)
    apex = curve.link_index("apex", rp.links)
    dress_slipped_overhand(cid, rope, apex, args.tighten_force)
    if not args.gravity:
        p.setGravity(0, 0, 0, physicsClientId=cid)
    return cid, rope, apex, knot(rope.centreline(), apex)[2]


def _level(args: argparse.Namespace, cid: int, rope: Rope, force: float, speed: float, **kw) -> TugReport:
    """One grip level: the standing end held, the other grab pulled at `speed` for --level-s, then
    held as long, limited to `force`."""
    return tug(
        cid,
        rope,
        force,
        speed,
        args.level_s,
        hold_s=args.level_s,
        anchor_first=True,
        sample_every=10**9,
        **kw,
    )


def _show(values: list, dressed_ok: list[bool]) -> str:
    """Per-seed levels: x = not a slip knot after dressing, - = never (released / held) up to the last level."""
    return ", ".join(
        "x" if not d else ("-" if v is None else f"{v:g}") for v, d in zip(values, dressed_ok, strict=True)
    )


def cmd_grip(args: argparse.Namespace) -> None:
    """Per seed, two fresh dressed knots. Loop pull (hold): standing end A held, the bight's apex
    pulled at rising force; held while the rope stays a slip knot and its free tail is drawn in by
    at most --max-drawn links. Tail pull (release): A held, the free end B pulled at rising force;
    released at the first level after which the whole rope and the cut piece read unknot."""
    gravity = "gravity on" if args.gravity else "gravity off after dressing"
    print(
        f"slipped overhand dressed at {args.tighten_force} N ({gravity}); each level pulls 0.2 m/s for "
        f"{args.level_s} s and holds {args.level_s} s. loop: A held, apex pulled at {args.levels} N, held while slip "
        f"and tail drawn in <= {args.max_drawn} links; tail: A held, free end pulled at {args.tail_levels} N"
    )
    print(
        "| variant | links | friction | dressed | loop held to N per seed | tail released at N per seed | "
        "all dressed seeds held N | released | steps/s |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in args.variant:
        to_params, install = VARIANTS[name]
        for links in args.links:
            rp = to_params(params_from(args, links))
            ok_dressed, held, released, speed = [], [], [], []
            for seed in range(args.seeds):
                t0 = time.perf_counter()
                steps = 0
                cid, rope, apex, ok = dressed(args, rp, seed, install)
                ok_dressed.append(ok)
                level_held = 0.0
                tail0 = free_tail_links(rope)
                for force in args.levels:
                    if not ok:
                        break
                    rep = _level(args, cid, rope, force, 0.2, links=(0, apex))
                    steps += rep.steps
                    ok = knot(rope.centreline(), apex)[2] and tail0 - free_tail_links(rope) <= args.max_drawn
                    if ok:
                        level_held = force
                held.append(level_held if ok_dressed[-1] else None)
                p.disconnect(cid)
                cid, rope, apex, ok = dressed(args, rp, seed, install)
                level_released = None
                for force in args.tail_levels:
                    if not ok:
                        break
                    rep = _level(args, cid, rope, force, 0.3)
                    steps += rep.steps
                    whole, cut, _ = knot(rope.centreline(), apex)
                    if whole == 1 and cut == 1:
                        level_released = force
                        break
                released.append(level_released if ok_dressed[-1] else None)
                p.disconnect(cid)
                speed.append(steps / (time.perf_counter() - t0))
            kept = [h for h, d in zip(held, ok_dressed, strict=True) if d]
            n_rel = sum(1 for r, d in zip(released, ok_dressed, strict=True) if d and r is not None)

            print(
                f"| {name} | {links} | {rp.friction:g} | {sum(ok_dressed)}/{len(ok_dressed)} | {_show(held, ok_dressed)} | "
                f"{_show(released, ok_dressed)} | {min(kept) if kept else 0:g} | {n_rel}/{sum(ok_dressed)} | {np.mean(speed):.0f} |",
                flush=True,
            )


def loop_span(args: argparse.Namespace, rp: RopeParams, seed: int, seconds: Iterable[float]) -> list[float]:
    """A crossed loop pinched at its crossing (both strands held there), hung in gravity: the loop's
    opening (m) at the given times, as a gripper would present it for threading."""
    cid, rope, _ = build("loop", rp, settings_from(args), seed)
    line = rope.centreline()
    # the two links nearest each other across the crossing: one on each strand
    d = np.linalg.norm(line[:, None] - line[None], axis=2)
    far = np.abs(np.arange(len(line))[:, None] - np.arange(len(line))[None]) > 6
    d[~far] = np.inf
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    i, j = min(i, rp.links - 1), min(j, rp.links - 1)
    for link in (i, j):
        hold(cid, rope, link)
    out, t, dt = [], 0.0, args.dt
    for target in sorted(seconds):
        while t < target - 1e-9:
            rope.before_step()
            p.stepSimulation(physicsClientId=cid)
            t += dt
        pts = rope.centreline()[min(i, j) : max(i, j) + 1]
        # opening: widest distance between points equally far from the pinch along either strand
        # (a round loop: its diameter; a collapsed hairpin: about its few-mm width)
        out.append(float(np.linalg.norm(pts - pts[::-1], axis=1).max()))
    p.disconnect(cid)
    return out


def cmd_loop(args: argparse.Namespace) -> None:
    times = (0.5, 1.0, 2.0)
    print(
        "crossed loop pinched at its crossing, gravity on: the loop's opening (mm; widest distance "
        "between points equally far from the pinch); laid open it is about 90 mm"
    )
    print(
        "| links | k N·m/rad | contact release | opening at "
        + " / ".join(f"{t:g}" for t in times)
        + " s (mean of seeds) |"
    )
    print("| --- | --- | --- | --- |")
    for links in args.links:
        for k in args.stiffness_list:
            for release in (True, False):
                if k == 0.0 and not release:
                    continue
                rp = replace(params_from(args, links, k), bend_release_on_contact=release)
                spans = np.array([loop_span(args, rp, s, times) for s in range(args.seeds)])
                print(
                    f"| {links} | {k:.3f} | {release} | "
                    + " / ".join(f"{v * 1e3:.0f}" for v in spans.mean(0))
                    + " |",
                    flush=True,
                )


def cmd_hold(args: argparse.Namespace) -> None:
    print(f"rope laid as a catenary, held by both end links 1.0 m apart in gravity for {args.seconds} s")
    print("| links | max joint gap mm | gap / segment | steps/s |")
    print("| --- | --- | --- | --- |")
    for links in args.links:
        rp = params_from(args, links)
        cid, rope, _ = build("hanging", rp, settings_from(args), 0)
        hold(cid, rope, 0)
        hold(cid, rope, links - 1)
        worst, n = 0.0, int(round(args.seconds / args.dt))
        t0 = time.perf_counter()
        for _ in range(n):
            rope.before_step()
            p.stepSimulation(physicsClientId=cid)
            worst = max(worst, rope.max_joint_gap_m())
        wall = time.perf_counter() - t0
        print(f"| {links} | {worst * 1e3:.2f} | {worst / rope.spacing_m:.3f} | {n / wall:.0f} |", flush=True)
        p.disconnect(cid)


def cmd_scene_hold(args: argparse.Namespace) -> None:
    from knotlab.messages import TrialSpec
    from knotlab.sim.world import World, WorldConfig

    print(f"the scenario's rope hung round both hands and tied to the box, robot still for {args.seconds} s")
    print("| seed | max joint gap mm | gap / segment |")
    print("| --- | --- | --- |")
    world = World(WorldConfig(physics=settings_from(args)))
    for seed in args.seed_list:
        world.reset(TrialSpec(f"hold-{seed}", knot="overhand", pattern=1, seed=seed))
        worst = 0.0
        for _ in range(int(round(args.seconds / world.dt_s))):
            world.hold_step()
            worst = max(worst, world.rope.max_joint_gap_m())
        print(f"| {seed} | {worst * 1e3:.2f} | {worst / world.rope.spacing_m:.3f} |", flush=True)
    world.close()


def main(argv: list[str] | None = None) -> None:
    default = RopeParams()
    ps = PhysicsSettings()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("experiment", choices=("speed", "tug", "grip", "loop", "hold", "scene-hold"))
    ap.add_argument("--links", type=int, nargs="+", default=[default.links])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--mass", type=float, default=default.mass_per_link_kg, help="kg per link")
    ap.add_argument("--friction", type=float, default=default.friction)
    ap.add_argument(
        "--stiffness",
        type=float,
        default=None,
        help="bending stiffness per joint, N·m/rad (default: from --stiffness-ei)",
    )
    ap.add_argument(
        "--stiffness-ei",
        type=float,
        default=default.bend_stiffness_nm_per_rad * default.spacing_m * 1e4,
        help="continuum bending stiffness EI in 1e-4 N·m^2 (k = EI / spacing)",
    )
    ap.add_argument(
        "--stiffness-list",
        type=float,
        nargs="+",
        default=[0.0, default.bend_stiffness_nm_per_rad],
        help="loop: per-joint stiffnesses to compare",
    )
    ap.add_argument("--dt", type=float, default=ps.time_step_s)
    ap.add_argument("--substeps", type=int, default=ps.substeps)
    ap.add_argument("--iterations", type=int, default=ps.solver_iterations)
    ap.add_argument("--constraint-erp", type=float, default=ps.constraint_erp)
    ap.add_argument(
        "--iteration-list",
        type=int,
        nargs="+",
        default=[10, ps.solver_iterations, 50],
        help="speed: solver iterations to compare",
    )
    ap.add_argument("--force", type=float, nargs="+", default=[10.0], help="tug: pull forces, N")
    ap.add_argument("--speed", type=float, default=0.3, help="tug: m/s each end")
    ap.add_argument("--duration", type=float, default=1.5, help="tug: s")
    ap.add_argument("--variant", nargs="+", default=["model"], choices=sorted(VARIANTS))
    ap.add_argument("--tighten-force", type=float, default=10.0, help="grip: dressing force, N")
    ap.add_argument(
        "--levels", type=float, nargs="+", default=[2.0, 5.0, 8.0, 12.0], help="grip: loop-pull forces, N"
    )
    ap.add_argument(
        "--tail-levels",
        type=float,
        nargs="+",
        default=[1.0, 2.0, 3.0, 5.0, 8.0],
        help="grip: tail-pull forces, N",
    )
    ap.add_argument("--level-s", type=float, default=0.6, help="grip: s of pulling and of holding per level")
    ap.add_argument("--max-drawn", type=int, default=3, help="grip: tail links a held bight may draw in")
    ap.add_argument(
        "--gravity",
        action="store_true",
        help="grip: keep gravity on after dressing (the 0.8 kg rope's own weight then loads the tail)",
    )
    ap.add_argument("--seconds", type=float, default=20.0, help="hold, scene-hold: s")
    ap.add_argument("--seed-list", type=int, nargs="+", default=[2, 0, 5], help="scene-hold: scenario seeds")
    args = ap.parse_args(argv)
    print(
        f"rope: {RopeParams.__name__} defaults except links={args.links} mass={args.mass} kg "
        f"friction={args.friction}; physics: dt={args.dt:.5f} s substeps={args.substeps} "
        f"iterations={args.iterations} constraint ERP={args.constraint_erp}; seeds={args.seeds}"
    )
    {
        "speed": cmd_speed,
        "tug": cmd_tug,
        "grip": cmd_grip,
        "loop": cmd_loop,
        "hold": cmd_hold,
        "scene-hold": cmd_scene_hold,
    }[args.experiment](args)


if __name__ == "__main__":
    main()
