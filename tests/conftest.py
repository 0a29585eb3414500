"""Shared fixtures: free loopback ports, isolated stack environments, processes that always die."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from knotlab.config import loopback_stack_env

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stack_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """Environment for one isolated stack: its own namespace, zenoh port, API port and data dir."""
    env = loopback_stack_env(
        free_port(),
        f"t{uuid.uuid4().hex[:8]}",
        KNOTLAB_API_PORT=str(free_port()),
        KNOTLAB_DATA=str(tmp_path / "data"),
        KNOTLAB_LOG_LEVEL="warning",
    )
    env.update(extra)
    return env


class Procs:
    """Starts processes and guarantees they are gone when the test ends."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, args: list[str], env: dict[str, str], **kw) -> subprocess.Popen:
        proc = subprocess.Popen(args, env=env, cwd=REPO, start_new_session=True, **kw)
        self.procs.append(proc)
        return proc

    def cleanup(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait()


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    """An isolated stack environment for this test."""
    return stack_env(tmp_path)


@pytest.fixture
def router(env: dict[str, str]) -> Iterator:
    """The stack's zenoh router, in the test process (as `knotlab up` runs it)."""
    from knotlab.bus import Bus
    from knotlab.config import load_settings

    bus = Bus(load_settings(env), service="router", mode="router", connect=[])
    yield bus
    bus.close()


@pytest.fixture
def procs() -> Iterator[Procs]:
    p = Procs()
    yield p
    p.cleanup()


def wait_until(predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


def untrained_checkpoint(folder: Path, seed: int = 0) -> dict:
    """A loadable CAE-LSTM checkpoint of the small config with random weights (no training: for
    plumbing tests); returns its config.json content."""
    import numpy as np
    import torch

    from knotlab.policy.cae_lstm_model import CAE, CONFIGS, Scaler, StepLSTM
    from knotlab.policy.cae_lstm_train import save_checkpoint

    cfg = CONFIGS["small"]
    torch.manual_seed(seed)
    scaler = Scaler(np.full(cfg.lstm_io, -1.0), np.full(cfg.lstm_io, 1.0))
    return save_checkpoint(folder, cfg, CAE(cfg), StepLSTM(cfg), scaler)
