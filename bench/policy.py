"""Speed of the learned policy: CAE-LSTM inference per control step and training throughput.

    .venv/bin/python bench/policy.py [--configs small paper] [--steps 200]

Inference: one `CaeLstmPolicy.act` (encode the camera image, one LSTM step, unscale) on random
weights of each config, one thread (a replica's setting), after 10 warm-up steps: the paper's
5 Hz loop leaves 200 ms a step. Training: one Adam step of the CAE on a batch of 24 images, and one
LSTM epoch over 30 sequences of 64 steps (the paper's experiment 1 is 30 sequences), on this
machine's CPU threads. Writes bench/results/policy.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from knotlab.machine import describe_machine
from knotlab.messages import Observation
from knotlab.policy.cae_lstm import CaeLstmPolicy
from knotlab.policy.cae_lstm_model import CAE, CONFIGS, Scaler, StepLSTM
from knotlab.policy.cae_lstm_train import TrainSettings, save_checkpoint, train_cae, train_lstm

HERE = Path(__file__).resolve().parent


def checkpoint(folder: Path, name: str) -> None:
    """A checkpoint of random weights (speed does not depend on what was learned)."""
    cfg = CONFIGS[name]
    scaler = Scaler(np.full(cfg.lstm_io, -1.0), np.full(cfg.lstm_io, 1.0))
    save_checkpoint(folder, cfg, CAE(cfg), StepLSTM(cfg), scaler)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--configs", nargs="+", default=["small", "paper"], choices=sorted(CONFIGS))
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "policy.json")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    threads = torch.get_num_threads()
    result: dict = {"bench": "policy", "machine": describe_machine(), "date": time.strftime("%Y-%m-%d")}
    for name in args.configs:
        with tempfile.TemporaryDirectory() as tmp:
            checkpoint(Path(tmp), name)
            policy = CaeLstmPolicy(Path(tmp))  # sets one thread
            image = rng.integers(0, 255, (128, 128, 3), dtype=np.uint8)
            obs = Observation("bench", 0, 0.0, np.zeros(14), 0.0, image)
            times = []
            for k in range(args.steps + 10):
                t0 = time.perf_counter()
                policy.act(obs)
                if k >= 10:
                    times.append(time.perf_counter() - t0)
        torch.set_num_threads(threads)
        cfg = CONFIGS[name]
        settings = TrainSettings(config=name, cae_epochs=1, lstm_epochs=3, keep="all")
        images = rng.integers(0, 255, (96, 128, 128, 3), dtype=np.uint8)
        cae = CAE(cfg)
        train_cae(cae, images[:24], settings, lambda i, loss: None)  # warm-up
        t0 = time.perf_counter()
        train_cae(cae, images, settings, lambda i, loss: None)  # 4 batches of 24
        cae_step_s = (time.perf_counter() - t0) / 4
        seqs = [rng.uniform(-1, 1, (64, cfg.lstm_io)) for _ in range(30)]
        lstm = StepLSTM(cfg)
        train_lstm(lstm, seqs, settings, lambda i, loss: None)  # warm-up
        t0 = time.perf_counter()
        train_lstm(lstm, seqs, settings, lambda i, loss: None)
        lstm_epoch_s = (time.perf_counter() - t0) / 3
        result[name] = {
            "act_ms_p50": round(float(np.median(times)) * 1e3, 2),
            "act_ms_p99": round(float(np.percentile(times, 99)) * 1e3, 2),
            "cae_train_step_s_batch24": round(cae_step_s, 3),
            "lstm_train_epoch_s_30x64": round(lstm_epoch_s, 4),
            "train_threads": threads,
        }
        r = result[name]
        print(
            f"policy {name}: act p50 {r['act_ms_p50']} ms, p99 {r['act_ms_p99']} ms (1 thread); training: CAE "
            f"{r['cae_train_step_s_batch24']} s per batch of 24, LSTM {r['lstm_train_epoch_s_30x64']} s per "
            f"epoch of 30x64 ({threads} threads)",
            flush=True,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
