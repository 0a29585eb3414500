"""The bus between real processes: no loss under BLOCK, liveliness loss seen fast, stacks apart, drops counted."""

from __future__ import annotations

import os
import signal
import time

from knotlab.bus import Bus
from knotlab.config import load_settings
from knotlab.directory import ServiceDirectory
from knotlab.messages import IMAGE_SHAPE, Observation

from conftest import PY, Procs, stack_env, wait_until


def test_observations_at_50hz_arrive_all_in_order(env, router, procs: Procs) -> None:
    with Bus(load_settings(env), service="test") as bus:
        key = bus.keys.trial("bus-test", "obs")
        sub = bus.subscribe_fifo(key, capacity=4096)
        pub = procs.start(
            [PY, "tests/bus_peers.py", "pub-obs", "--key", key, "--count", "250", "--hz", "50"], env
        )
        steps: list[int] = []
        deadline = time.monotonic() + 30
        while len(steps) < 250 and time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.002)
                continue
            obs = bus.decode(sample, Observation)
            assert obs is not None
            assert obs.image.shape == IMAGE_SHAPE and len(sample.payload.to_bytes()) > 49_000
            steps.append(obs.step)
        assert pub.wait(timeout=10) == 0
        assert steps == list(range(250))
        assert bus.drops.snapshot() == {}


def test_garbage_is_dropped_counted_and_the_subscriber_survives(env, router, procs: Procs) -> None:
    with Bus(load_settings(env), service="test") as bus:
        key = bus.keys.trial("bus-test", "obs")
        sub = bus.subscribe_fifo(key)
        procs.start([PY, "tests/bus_peers.py", "pub-garbage", "--key", key], env).wait(timeout=20)
        good = []
        deadline = time.monotonic() + 10
        while not good and time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.01)
                continue
            msg = bus.decode(sample, Observation)
            if msg is not None:
                good.append(msg)
        assert len(good) == 1
        drops = bus.drops.snapshot()
        assert drops == {"truncated": 3, "foreign": 1, "version": 1, "unknown_type": 1, "oversized": 1}, drops


def test_kill_9_of_a_service_is_seen_within_1s(env, router, procs: Procs) -> None:
    with Bus(load_settings(env), service="test") as bus:
        directory = ServiceDirectory(bus)
        sim = procs.start([PY, "-m", "knotlab.sim.service"], env)
        assert directory.wait_for(lambda live: any(s.kind == "sim" for s in live), 20)
        os.kill(sim.pid, signal.SIGKILL)
        t0 = time.monotonic()
        gone = directory.wait_for(lambda live: not any(s.kind == "sim" for s in live), 5)
        elapsed = time.monotonic() - t0
        directory.close()
        assert gone and elapsed < 1.0, f"token loss seen after {elapsed:.2f} s"


def test_two_stacks_do_not_hear_each_other(tmp_path, procs: Procs) -> None:
    env_a, env_b = stack_env(tmp_path / "a"), stack_env(tmp_path / "b")
    ra = Bus(load_settings(env_a), service="router", mode="router", connect=[])
    rb = Bus(load_settings(env_b), service="router", mode="router", connect=[])
    try:
        procs.start([PY, "-m", "knotlab.sim.service"], env_a)
        procs.start([PY, "-m", "knotlab.policy.service"], env_b)
        with Bus(load_settings(env_a), service="a") as a, Bus(load_settings(env_b), service="b") as b:
            # A liveliness query answers empty when it times out on a loaded machine (CI ran the
            # suite two tests at a time beside a sim): poll until each stack sees its own service,
            # then read both several times, every reading of each a stack's own kind only.
            def kinds(bus: Bus) -> list[str]:
                return [k for k, _ in bus.live_services(timeout_s=3.0)]

            assert wait_until(lambda: kinds(a) == ["sim"] and kinds(b) == ["policy"], 30)
            for _ in range(3):
                time.sleep(0.3)
                seen_a, seen_b = kinds(a), kinds(b)
                assert "policy" not in seen_a and "sim" not in seen_b, (seen_a, seen_b)
            # data does not cross either: b publishes on a's key layout, a hears nothing
            key_a = a.keys.trial("x", "event")
            sub = a.subscribe_fifo(key_a)
            b.session.put(key_a, b"hello")
            b.session.put(b.keys.trial("x", "event"), b"hello")
            time.sleep(0.5)
            assert sub.try_recv() is None
    finally:
        ra.close()
        rb.close()


def test_bad_config_stops_a_service_with_one_line(env, procs: Procs) -> None:
    import subprocess

    for var, value in [
        ("KNOTLAB_API_PORT", "eighty"),
        ("KNOTLAB_ZENOH_CONNECT", "localhost:7447"),
        ("KNOTLAB_NOPE", "1"),
    ]:
        bad = dict(env, **{var: value})
        out = subprocess.run(
            [PY, "-m", "knotlab.sim.service"], env=bad, capture_output=True, text=True, timeout=30
        )
        assert out.returncode == 2
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and var in lines[0], out.stderr
