"""One learned-policy replica serving 1, 4 and 16 trials at once: control steps answered per second.

    .venv/bin/python bench/replica.py [--trials 1 4 16] [--steps 100] [--config small]

Starts a zenoh router (as `knotlab up` does) and one real policy replica process
(`knotlab.policy.service --capacity 16`) loaded with a CAE-LSTM checkpoint of random weights (speed
does not depend on what was learned). For each count, binds that many trials on the replica, then
plays them in lockstep from this process: every trial's observation of a step (a 128x128x3 image,
joints, proximity) goes out, and the step is over when every trial's command has come back. Steps
per second is commands answered per second of wall time, over ``--steps`` steps after 5 warm-up
steps; the paper's 5 Hz loop needs 5 per trial. Writes bench/results/replica.json.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from knotlab.bus import Bus
from knotlab.codec import encode
from knotlab.config import load_settings, loopback_stack_env
from knotlab.directory import ServiceDirectory
from knotlab.machine import describe_machine
from knotlab.messages import IMAGE_SHAPE, Command, Observation, TrialSpec

HERE = Path(__file__).resolve().parent
WARMUP = 5
CONTROL_HZ = 5.0  # the paper's loop: what each trial needs from its replica


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def play(bus: Bus, policy_id: str, count: int, steps: int) -> dict[str, float]:
    """Bind ``count`` trials on the replica and step them together; the timing of ``steps`` steps."""
    keys = bus.keys
    tids = [f"bench-{count}-{i}" for i in range(count)]
    for tid in tids:
        spec = TrialSpec(tid, knot="overhand", pattern=1, seed=20000, policy="cae-lstm").validated()
        answer = list(bus.query_json(keys.policy_open(policy_id), payload=encode(spec), timeout_s=30))
        if not answer or "error" in answer[0]:
            sys.exit(f"replica {policy_id} refused {tid}: {answer}")
    subs = {tid: bus.subscribe_fifo(keys.trial(tid, "cmd"), 64) for tid in tids}
    pubs = {tid: bus.publisher(keys.trial(tid, "obs")) for tid in tids}
    for tid in tids:
        if not bus.wait_for_subscribers(keys.trial(tid, "obs"), timeout_s=20):
            sys.exit(f"the replica never subscribed to {tid}'s observations")
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, IMAGE_SHAPE, dtype=np.uint8)
    joints = np.zeros(14)
    step_s = []
    for step in range(WARMUP + steps):
        t0 = time.perf_counter()
        for tid in tids:
            pubs[tid].put(encode(Observation(tid, step, step / CONTROL_HZ, joints, 0.0, image)))
        waiting = set(tids)
        deadline = time.monotonic() + 30
        while waiting:
            if time.monotonic() > deadline:
                sys.exit(f"no command for step {step} from {sorted(waiting)}")
            for tid in list(waiting):
                sample = subs[tid].try_recv()
                if sample is None:
                    continue
                cmd = bus.decode(sample, Command)
                if cmd is not None and cmd.step == step:
                    waiting.discard(tid)
            if waiting:
                time.sleep(0.0002)
        if step >= WARMUP:
            step_s.append(time.perf_counter() - t0)
    for tid in tids:
        list(
            bus.query_json(
                keys.policy_close(policy_id), payload=json.dumps({"trial_id": tid}).encode(), timeout_s=5
            )
        )
        subs[tid].undeclare()
    ms = np.array(step_s) * 1e3
    total = float(np.sum(step_s))
    return {
        "trials": count,
        "steps": steps,
        "commands_per_s": round(count * steps / total, 1),
        "step_ms_p50": round(float(np.percentile(ms, 50)), 2),
        "step_ms_p99": round(float(np.percentile(ms, 99)), 2),
        "trials_at_5hz": int(count * steps / total // CONTROL_HZ),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", nargs="+", type=int, default=[1, 4, 16])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--config", default="small", choices=["small", "paper"])
    parser.add_argument("--out", type=Path, default=HERE / "results" / "replica.json")
    args = parser.parse_args()
    sys.path.insert(0, str(HERE))
    from policy import checkpoint  # bench/policy.py: a checkpoint of random weights

    capacity = max(args.trials)
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint(Path(tmp) / "model", args.config)
        port = _free_port()
        env = loopback_stack_env(
            port, f"bench{port}", KNOTLAB_LOG_LEVEL="warning", KNOTLAB_MODEL_DIR=str(Path(tmp) / "model")
        )
        settings = load_settings(env)
        router = Bus(settings, service="router", mode="router", connect=[])
        replica = subprocess.Popen(
            [sys.executable, "-m", "knotlab.policy.service", "--capacity", str(capacity)], env=env
        )
        rows = []
        try:
            with Bus(settings, service="bench") as bus:
                directory = ServiceDirectory(bus)
                if not directory.wait_for(lambda live: any(s.kind == "policy" for s in live), 60):
                    sys.exit("the policy replica never came up")
                policy_id = directory.live("policy")[0].sid
                for count in args.trials:
                    rows.append(play(bus, policy_id, count, args.steps))
                    r = rows[-1]
                    print(
                        f"replica ({args.config}) serving {count} trial(s): {r['commands_per_s']} commands/s, "
                        f"a lockstep step p50 {r['step_ms_p50']} ms, p99 {r['step_ms_p99']} ms "
                        f"(room for {r['trials_at_5hz']} trials at 5 Hz)",
                        flush=True,
                    )
                directory.close()
        finally:
            replica.terminate()
            replica.wait(timeout=20)
            router.close()
    out = {
        "bench": "replica",
        "config": args.config,
        "what": "one policy replica process, N trials bound, lockstep steps from one client over zenoh",
        "rows": rows,
        "machine": describe_machine(),
        "date": time.strftime("%Y-%m-%d"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
