#!/usr/bin/env python
"""Random search over the `stacked` plan's parameters (docs/motions.md, "What it would take", 3):
instead of another hand-tuned round, sample the parameters that matter and let the judge score.

    python scripts/motion_search.py --trials 200 --workers 1 --out data/search/stacked.jsonl

Each candidate plays `scripts/motion_probe.py`'s `stacked` plan on the real World (1.6 m rope by
default: the rope budget the fourth round found the plan needs) and is judged by the world's
judge (hands open, robot out of the way, tug). One JSON line per candidate: its parameters, the
knot read right before the judge under the three closures, the judge's verdict, wall time. The
file is appended to, so a search resumes; the summary at the end counts outcomes. A development
tool: what it finds is written into docs/motions.md, never used as a policy by itself.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # motion_probe lives beside this script

SPACE = {  # name: (low, high); angles in degrees, lengths in m
    "left_x": (0.44, 0.56),
    "left_y": (-0.04, 0.06),
    "left_z": (0.95, 1.08),
    "left_pitch": (25.0, 50.0),
    "left_yaw": (-60.0, 0.0),
    "grab_below": (0.14, 0.24),
    "right_pitch": (-10.0, 35.0),
    "right_yaw": (30.0, 80.0),
    "cross_steps": (8, 24),
    "settle_steps": (4, 40),
    "shed_x": (0.35, 0.45),
    "shed_y": (-0.35, -0.20),
    "shed_z": (0.95, 1.05),
    "shed_pitch": (-75.0, -40.0),
    "end_y": (0.20, 0.35),
}


def sample(rng: np.random.Generator) -> dict:
    c = {}
    for name, (lo, hi) in SPACE.items():
        c[name] = (
            int(rng.integers(lo, hi + 1)) if isinstance(lo, int) else round(float(rng.uniform(lo, hi)), 4)
        )
    c["aim"] = bool(rng.integers(0, 2))
    return c


def perturb(rng: np.random.Generator, base: dict, scale: float) -> dict:
    """A candidate near ``base``: each parameter moved by a normal step of ``scale`` x its range."""
    c = {}
    for name, (lo, hi) in SPACE.items():
        v = float(np.clip(base[name] + rng.normal(0.0, scale * (hi - lo)), lo, hi))
        c[name] = int(round(v)) if isinstance(lo, int) else round(v, 4)
    c["aim"] = bool(base["aim"]) if rng.random() > 0.2 else not base["aim"]
    return c


def run_candidate(job: tuple[int, dict, int, float]) -> dict:
    import contextlib
    import io

    import motion_probe as mp_probe

    from knotlab import topology
    from knotlab.messages import TrialSpec
    from knotlab.policy.motions import HandPose

    index, c, seed, rope_length = job
    spec = TrialSpec(
        f"search-{index}", knot="overhand", pattern=1, seed=seed, randomise=seed != 20000,
        rope_params={"length_m": rope_length},
    )  # fmt: skip
    deg = math.radians
    a = argparse.Namespace(
        left=HandPose((c["left_x"], c["left_y"], c["left_z"]), deg(c["left_pitch"]), deg(c["left_yaw"])),
        grab_below=c["grab_below"],
        right_pitch=c["right_pitch"],
        right_yaw=c["right_yaw"],
        cross_steps=c["cross_steps"],
        settle_steps=c["settle_steps"],
        aim=c["aim"],
        stop_after_close=False,
        shed=HandPose((c["shed_x"], c["shed_y"], c["shed_z"]), deg(c["shed_pitch"])),
        left_end=HandPose((0.40, c["end_y"], 1.05), deg(30.0)),
    )
    t0 = time.perf_counter()
    log = io.StringIO()
    try:
        with contextlib.redirect_stdout(log):
            pr = mp_probe.Probe(spec, pictures=False)
            mp_probe.stacked(pr, a)
            before = {}
            for closure in topology.CLOSURES:
                try:
                    before[closure] = topology.analyse(pr.world.rope.centreline(), closure=closure).knot
                except topology.TopologyError:
                    before[closure] = "unreadable"
            res = pr.world.judge()
        out = {
            "knot_found": res.knot_found,
            "success": bool(res.success),
            "reason": res.reason,
            "before_judge": before,
        }
        out["grasps"] = log.getvalue().count("grasp:made")
    except Exception as exc:  # a candidate that breaks the probe is a result too
        out = {"knot_found": "error", "success": False, "reason": repr(exc)}
    return {"index": index, "seed": seed, "params": c, **out, "wall_s": round(time.perf_counter() - t0, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0, help="the search's random seed")
    ap.add_argument(
        "--scenario-seeds", type=int, nargs="+", default=[20000], help="20000 = the nominal state"
    )
    ap.add_argument("--rope-length", type=float, default=1.6)
    ap.add_argument("--out", type=Path, default=Path("data/search/stacked.jsonl"))
    ap.add_argument(
        "--around",
        type=Path,
        help="sample near the candidates of this JSONL whose right hand grasped the rope (a second phase)",
    )
    ap.add_argument("--scale", type=float, default=0.08, help="--around: step as a fraction of each range")
    a = ap.parse_args()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    done = len(a.out.read_text().splitlines()) if a.out.exists() else 0
    rng = np.random.default_rng(a.seed)
    if a.around:
        seeds = [json.loads(line) for line in a.around.read_text().splitlines()]
        seeds = [r["params"] for r in seeds if r.get("grasps", 0) > 0 and "params" in r]
        if not seeds:
            ap.error(f"--around {a.around}: no candidate there grasped the rope")
        draws = [perturb(rng, seeds[int(rng.integers(len(seeds)))], a.scale) for _ in range(done + a.trials)]
    else:
        draws = [sample(rng) for _ in range(done + a.trials)]
    candidates = draws[done:]  # resume: the same draws, the done ones skipped
    jobs = [
        (done + k, c, a.scenario_seeds[(done + k) % len(a.scenario_seeds)], a.rope_length)
        for k, c in enumerate(candidates)
    ]
    counts: dict[str, int] = {}
    with mp.get_context("spawn").Pool(a.workers) as pool, a.out.open("a") as f:
        for rec in pool.imap_unordered(run_candidate, jobs):
            f.write(json.dumps(rec) + "\n")
            f.flush()
            counts[rec["knot_found"]] = counts.get(rec["knot_found"], 0) + 1
            before = ",".join(sorted(set(rec.get("before_judge", {}).values())))
            print(
                f"[{rec['index']}] {rec['knot_found']:<10} before judge: {before:<18} grasps {rec.get('grasps', '-')} "
                f"{rec['wall_s']} s",
                flush=True,
            )
    print("outcomes:", json.dumps(counts))


if __name__ == "__main__":
    main()
