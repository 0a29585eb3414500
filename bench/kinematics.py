"""Speed of the pieces a control step and the judge lean on: inverse kinematics and knot reading.

    .venv/bin/python bench/kinematics.py

IK: 200 random reachable poses in the work area, each solved from the home posture (the policy
solves two per 5 Hz control step). Topology: `knotlab.topology.analyse` of a 150-point open
trefoil with noise (the judge reads the rope twice). Writes bench/results/kinematics.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from knotlab import robot as rb
from knotlab import topology
from knotlab.machine import describe_machine

HERE = Path(__file__).resolve().parent


def trefoil(n: int) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t), -np.sin(3 * t)], 1)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--poses", type=int, default=200)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "kinematics.json")
    args = parser.parse_args()
    rng = np.random.default_rng(11)
    ik_s, misses = [], 0
    for k in range(args.poses):
        side = rb.SIDES[k % 2]
        home = np.array(rb.HOME_Q[rb.arm_slice(side)])
        target = rb.fk(side, home + rng.uniform(-0.6, 0.6, 6))
        t0 = time.perf_counter()
        misses += not rb.solve_ik(side, target, home).success
        ik_s.append(time.perf_counter() - t0)
    rope = trefoil(150)[:140] + rng.normal(0.0, 0.01, (140, 3))  # an open, noisy trefoil
    topology.analyse(rope)
    topo_s = []
    for seed in range(20):
        t0 = time.perf_counter()
        topology.analyse(rope, seed=seed)
        topo_s.append(time.perf_counter() - t0)
    result = {
        "bench": "kinematics",
        "ik_ms_p50": round(float(np.median(ik_s)) * 1e3, 3),
        "ik_ms_p99": round(float(np.percentile(ik_s, 99)) * 1e3, 3),
        "ik_failures": misses,
        "poses": args.poses,
        "analyse_ms_p50": round(float(np.median(topo_s)) * 1e3, 2),
        "machine": describe_machine(),
        "date": time.strftime("%Y-%m-%d"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"kinematics: IK p50 {result['ik_ms_p50']} ms, p99 {result['ik_ms_p99']} ms ({misses} of "
        f"{args.poses} unsolved); topology.analyse p50 {result['analyse_ms_p50']} ms"
    )


if __name__ == "__main__":
    main()
