#!/usr/bin/env python
"""Does the rope behave like a cord? The rows of docs/rope.md "Cord behaviour", measured per seed.

    python scripts/cord_behaviour.py                       # the shipped rope, seeds 0-4
    python scripts/cord_behaviour.py --model old           # sessions 1-3: torque bending, 80 links, 1 pass
    python scripts/cord_behaviour.py --seeds 10 --rope bend_yield_nm=0.02 --physics solver_iterations=50
    python scripts/cord_behaviour.py --pictures docs/img   # cantilever and pinched loop, old and new
    python scripts/cord_behaviour.py --scene-start         # the scenario's start, 20 seeds, 2 s held

Rows (knotlab.sim.rope_checks): cantilever droop and tip path (a 10 cm end clamped level, 2 s),
tail settle (a 30 cm tail from a clamp pushed 3 cm and let go, spread over 1.5-2.0 s), free fall
(a 40 cm rope, time to fall 1 m), released coil (one 3 cm turn with 20 cm ends on a table, the
ends' path over 3 s), pinched loop (a 40 cm crossed loop pinched at its crossing, widest horizontal
extent after 1 s). Prints one Markdown table; a row per seed and a summary against the targets.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from knotlab.sim import rope_checks as rc
from knotlab.sim.physics import PhysicsSettings
from knotlab.sim.rope import RopeParams

# (row, report field, target, is the target an upper bound)
TARGETS = {
    "droop_cm": (3.0, True),
    "tip_path_cm": (1.0, True),
    "tail_spread_cm": (1.0, True),
    "fall_1m_s": (0.5, True),
    "coil_end_path_cm": (5.0, True),
    "loop_width_cm": (8.0, False),
}


def model(name: str, rope_sets: list[str], physics_sets: list[str]) -> tuple[RopeParams, PhysicsSettings]:
    rope, physics = RopeParams(), PhysicsSettings()
    if name == "old":
        rope = replace(rope, bending="torque", links=80)
        physics = physics.overridden(["non_contact_inner_iterations=1"])
    kinds = {f.name: f.type for f in fields(RopeParams)}
    changes: dict[str, object] = {}
    for text in rope_sets:
        key, _, value = text.partition("=")
        if key not in kinds:
            raise SystemExit(f"--rope {text!r}: unknown RopeParams field; known: {sorted(kinds)}")
        kind = kinds[key]
        changes[key] = (
            value.lower() in ("1", "true")
            if kind == "bool"
            else int(value)
            if kind == "int"
            else value
            if kind == "str"
            else float(value)
        )
    try:
        return replace(rope, **changes), physics.overridden(physics_sets)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def measure(rope: RopeParams, physics: PhysicsSettings, seed: int) -> dict[str, float]:
    c = rc.cantilever(rope, physics, seed)
    t = rc.tail_settle(rope, physics, seed)
    f = rc.free_fall(rope, physics, seed)
    k = rc.released_coil(rope, physics, seed)
    loop = rc.pinched_loop(rope, physics, seed)
    return {
        "droop_cm": 100 * c.droop_m,
        "tip_path_cm": 100 * c.tip_path_m,
        "tail_spread_cm": 100 * t.spread_m,
        "fall_1m_s": f.fall_time_s,
        "coil_end_path_cm": 100 * k.end_path_m,
        "loop_width_cm": 100 * loop.width_m,
    }


def pictures(out: Path) -> None:
    """Side views of the cantilever and the pinched loop, as laid and after, old and new model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    models = [("old (torque bending)", model("old", [], [])), ("new (solver bending)", model("new", [], []))]

    def side_views(name: str, check, height_in: float, after: str, title: str, annotate) -> None:
        fig, axes = plt.subplots(1, 2, figsize=(9, height_in), sharey=True)
        for ax, (label, (rope, physics)) in zip(axes, models, strict=True):
            r = check(rope, physics, 0)
            for line, style, moment in ((r.line_before, "--", "laid"), (r.line_after, "-", after)):
                ax.plot(100 * line[:, 0], 100 * (line[:, 2] - 1.0), style, marker=".", ms=3, label=moment)
            ax.set_title(f"{label}: {annotate(ax, rope, r)}")
            ax.set_xlabel("x (cm)")
            ax.set_aspect("equal")
            ax.legend(fontsize=7)
        axes[0].set_ylabel("z - 1 m (cm)")
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)

    def clamped(ax, rope, r) -> str:
        ax.axvspan(0, 100 * 6 * rope.spacing_m, color="0.85", label="clamped (6 links)")
        return f"droop {100 * r.droop_m:.1f} cm"

    def pinch(ax, rope, r) -> str:
        ax.plot([0], [0], "kx", ms=10, label="pinch")
        return f"widest {100 * r.width_m:.1f} cm"

    side_views(
        "rope_cantilever.png", rc.cantilever, 3.2, "after 2 s",
        "A 10 cm free end clamped level (rope_checks.cantilever, seed 0)", clamped,
    )  # fmt: skip
    side_views(
        "rope_pinched_loop.png", rc.pinched_loop, 4.2, "after 1 s",
        "A 40 cm crossed loop pinched at its crossing (rope_checks.pinched_loop, seed 0)", pinch,
    )  # fmt: skip
    print(f"wrote {out / 'rope_cantilever.png'} and {out / 'rope_pinched_loop.png'}")


def scene_start(seeds: int) -> None:
    """The scenario's initial state for overhand patterns 1-3 and the bowknot in turn (seed i gets
    condition i % 4), settled, then 2 s held still: does the rope still touch both hands?"""
    from knotlab.messages import TrialSpec
    from knotlab.sim.world import World

    conditions = (("overhand", 1), ("overhand", 2), ("overhand", 3), ("bowknot", None))
    world = World()
    kept = 0
    print("| seed | knot | pattern | on left | on right | max joint gap / segment |")
    print("| --- | --- | --- | --- | --- | --- |")
    try:
        for seed in range(seeds):
            knot, pattern = conditions[seed % 4]
            world.reset(TrialSpec(f"start-{seed}", knot=knot, pattern=pattern, seed=seed))
            gap = 0.0
            for _ in range(int(round(2.0 / world.dt_s))):
                world.hold_step()
                gap = max(gap, world.rope.max_joint_gap_m())
            left, right = world._rope_contacts("left"), world._rope_contacts("right")
            on = (bool(left[0] | left[1]), bool(right[0] | right[1]))
            kept += all(on)
            print(
                f"| {seed} | {knot} | {pattern or '-'} | {on[0]} | {on[1]} | {gap / world.rope.spacing_m:.3f} |",
                flush=True,
            )
    finally:
        world.close()
    print(f"rope on both hands after 2 s: {kept}/{seeds}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", choices=("new", "old"), default="new")
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (0: as laid, else perturbed)")
    parser.add_argument("--rope", nargs="*", default=[], metavar="FIELD=VALUE", help="RopeParams overrides")
    parser.add_argument(
        "--physics", nargs="*", default=[], metavar="FIELD=VALUE", help="PhysicsSettings overrides"
    )
    parser.add_argument("--pictures", type=Path, metavar="DIR", help="draw the pictures into DIR and stop")
    parser.add_argument(
        "--scene-start", action="store_true", help="the scenario's start held 2 s, --seeds 20 by default"
    )
    args = parser.parse_args()
    if args.pictures:
        pictures(args.pictures)
        return
    if args.scene_start:
        scene_start(args.seeds if args.seeds != 5 else 20)
        return
    rope, physics = model(args.model, args.rope, args.physics)
    print(
        f"model {args.model}: bending={rope.bending} rope overrides {args.rope} physics overrides {args.physics}"
    )
    names = list(TARGETS)
    print("| seed | " + " | ".join(names) + " | wall s |")
    print("| --- " * (len(names) + 2) + "|")
    rows = []
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        row = measure(rope, physics, seed)
        rows.append(row)
        cells = " | ".join(f"{row[n]:.2f}" for n in names)
        print(f"| {seed} | {cells} | {time.perf_counter() - t0:.1f} |", flush=True)
    met = []
    for n in names:
        target, upper = TARGETS[n]
        values = np.array([r[n] for r in rows])
        ok = values <= target if upper else values >= target
        met.append(f"{int(ok.sum())}/{len(rows)}")
    print(
        "| target | "
        + " | ".join(("<= " if TARGETS[n][1] else ">= ") + f"{TARGETS[n][0]:g}" for n in names)
        + " | |"
    )
    print("| seeds meeting it | " + " | ".join(met) + " | |")


if __name__ == "__main__":
    main()
