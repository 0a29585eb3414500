#!/usr/bin/env python
"""Measure the expert's bowknot with some of its settings changed, on development seeds, in parallel.

    python scripts/bow_variants.py --seeds 20020-20039 --workers 2 --out data/search/bow.jsonl
    python scripts/bow_variants.py --seeds 20020-20039 --set BOW_RIGHT_APART_Y_M=-0.16 --out data/search/bow.jsonl
    python scripts/bow_variants.py --summary data/search/bow.jsonl

``--set NAME=VALUE`` replaces a number of ``knotlab.policy.motions`` (the bowknot's constants:
BOW_GRAB_Z_M, BOW_GRAB_OPEN_M, BOW_RIGHT_APART_Y_M, ...) in every worker before its trials; the
shipped expert plays the trial and the world's judge decides. One JSON line per trial (appended, so
a run resumes and variants pile up in one file): the settings, the verdict, the bights as the hands
held the rope and after the tug, the right's grasps from the sim's events, the expert's log.
``--scene NAME=VALUE`` replaces a number of the world's ``SceneGeometry`` (bow_arch_m,
bow_left_tail_m, ...) the same way, and ``--steps FIELD=N`` a step count of ``motions.BOW_STEPS``
(right_level, apart, ...: a shorter trial). ``--summary`` prints bows per setting and commit (each row keeps the commit that played it). A development tool: seeds below 20000 are refused (100-119
and 1000-1019 are evaluation seeds), and what it finds is written into docs/motions.md.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    if min(out) < 20000:
        raise SystemExit(
            "bow_variants: develop on seeds >= 20000 (100-119 and 1000-1019 are evaluation seeds)"
        )
    return out


def _settings(pairs: list[str]) -> dict[str, float]:
    from knotlab.policy import motions as mo

    out: dict[str, float] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not hasattr(mo, name) or not isinstance(getattr(mo, name), int | float):
            raise SystemExit(
                f"bow_variants: --set {pair!r}: expected NAME=NUMBER with NAME a number of motions"
            )
        out[name] = type(getattr(mo, name))(float(value))
    return out


def _steps(pairs: list[str]) -> dict[str, int]:
    from dataclasses import fields

    from knotlab.policy import motions as mo

    names = [f.name for f in fields(mo.BowSteps)]
    out: dict[str, int] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or name not in names or not value.isdigit():
            raise SystemExit(f"bow_variants: --steps {pair!r}: expected FIELD=N with FIELD one of {names}")
        out[name] = int(value)
    try:
        replace(mo.BOW_STEPS, **out)  # BowSteps checks the counts: a move needs at least one step
    except ValueError as exc:
        raise SystemExit(f"bow_variants: --steps: {exc}") from None
    return out


def _scene(pairs: list[str]) -> dict[str, float]:
    from knotlab.sim.scenario import SceneGeometry

    out: dict[str, float] = {}
    base = SceneGeometry()
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if (
            not sep
            or not isinstance(getattr(base, name, None), int | float)
            or isinstance(getattr(base, name), bool)
        ):
            raise SystemExit(
                f"bow_variants: --scene {pair!r}: expected NAME=NUMBER with NAME a number of SceneGeometry"
            )
        out[name] = type(getattr(base, name))(float(value))
    return out


_SCENE: dict[str, float] = {}


def _init(settings: dict[str, float], scene: dict[str, float], steps: dict[str, int]) -> None:
    from knotlab.policy import motions as mo

    for name, value in settings.items():
        setattr(mo, name, value)
    mo.BOW_STEPS = replace(mo.BOW_STEPS, **steps)  # the expert reads it when it is made
    _SCENE.update(scene)


def _trial(seed: int) -> dict:
    from knotlab.inproc import run_trial
    from knotlab.messages import TrialSpec
    from knotlab.policy.expert import ExpertPolicy
    from knotlab.sim.scenario import SceneGeometry
    from knotlab.sim.world import World, WorldConfig

    world = World(WorldConfig(scene=replace(SceneGeometry(), **_SCENE)))
    policy, events = ExpertPolicy(), []
    t0 = time.perf_counter()
    try:
        res = run_trial(world, policy, TrialSpec(f"bow-var-{seed}", knot="bowknot", seed=seed), events=events)
    finally:
        world.close()
    inv = res.invariants or {}
    return {
        "seed": seed,
        "success": bool(res.success),
        "knot": res.knot_found,
        "reason": res.reason,
        "held_bights": (inv.get("held") or {}).get("bights"),
        "after_bights": (inv.get("after_tug") or {}).get("bights"),
        "right_grasps": [
            (e.step, e.name, e.detail.get("link"))
            for e in events
            if e.kind == "grasp" and e.detail.get("side") == "right"
        ],
        "log": policy.log,
        "held_back": policy.held_back,
        "wall_s": round(time.perf_counter() - t0, 1),
        "control_steps": res.steps,
    }


def summary(path: Path) -> None:
    rows: dict[str, list[dict]] = defaultdict(list)
    for line in path.read_text().splitlines():
        r = json.loads(line)
        rows[json.dumps({**r["settings"], "code": r.get("commit", "?")}, sort_keys=True)].append(r)
    print("| settings | bows | failed seeds (knot) |\n| --- | --- | --- |")
    for key, rs in rows.items():
        fails = ", ".join(f"{r['seed']} ({r['knot']})" for r in rs if not r["success"])
        print(f"| {key} | {sum(r['success'] for r in rs)}/{len(rs)} | {fails} |")


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=_seeds, help="e.g. 20020-20039 (development seeds only)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a motions constant")
    ap.add_argument(
        "--scene", action="append", default=[], metavar="NAME=VALUE", help="a SceneGeometry number"
    )
    ap.add_argument("--steps", action="append", default=[], metavar="FIELD=N", help="a BowSteps step count")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("data/search/bow.jsonl"))
    ap.add_argument("--summary", type=Path, help="print bows per setting of this file and stop")
    a = ap.parse_args(argv)
    if a.summary:
        summary(a.summary)
        return
    if not a.seeds:
        ap.error("--seeds is required")
    steps = _steps(a.steps)
    settings = {
        **_settings(a.set),
        **{f"scene.{k}": v for k, v in _scene(a.scene).items()},
        **{f"steps.{k}": v for k, v in steps.items()},
    }
    # the rows say which code played them: "the shipped settings" change from commit to commit
    here = Path(__file__).resolve().parent
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True
    ).stdout.strip()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    bows = 0
    motions = {k: v for k, v in settings.items() if "." not in k}
    scene = {k[len("scene.") :]: v for k, v in settings.items() if k.startswith("scene.")}
    with (
        mp.get_context("spawn").Pool(a.workers, _init, (motions, scene, steps)) as pool,
        a.out.open("a") as f,
    ):
        for i, row in enumerate(pool.imap(_trial, a.seeds), 1):
            row["settings"], row["commit"] = settings, commit
            f.write(json.dumps(row) + "\n")
            f.flush()
            bows += row["success"]
            print(
                f"[{i}/{len(a.seeds)}] seed {row['seed']}: {row['knot']} ({row['wall_s']} s, {row['control_steps']} steps) {row['log'][-1:]}",
                flush=True,
            )
    print(f"bows {bows} of {len(a.seeds)} with {settings or 'the shipped settings'} (code {commit})")


if __name__ == "__main__":
    main(sys.argv[1:])
