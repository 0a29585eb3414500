"""The sim service over zenoh: a real sim process, a test client in the policy's place."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from knotlab.bus import Bus
from knotlab.codec import encode
from knotlab.config import load_settings
from knotlab.directory import ServiceDirectory
from knotlab.messages import Command, Event, Observation, Result, State, TrialSpec

from conftest import PY, Procs, stack_env


@pytest.fixture
def stack(tmp_path, procs: Procs):
    env = stack_env(tmp_path, KNOTLAB_COMMAND_TIMEOUT_S="2")
    router = Bus(load_settings(env), service="router", mode="router", connect=[])
    procs.start([PY, "-m", "knotlab.sim.service"], env)
    bus = Bus(load_settings(env), service="client")
    directory = ServiceDirectory(bus)
    assert directory.wait_for(lambda live: any(s.kind == "sim" for s in live), 30)
    sid = directory.live("sim")[0].sid
    yield bus, sid
    directory.close()
    bus.close()
    router.close()


def _start(bus: Bus, sid: str, spec: TrialSpec) -> dict:
    replies = list(bus.query_json(bus.keys.sim_start(sid), payload=encode(spec), timeout_s=30))
    assert len(replies) == 1
    return replies[0]


def _drain(sub, bus: Bus, kind):
    out = []
    while (sample := sub.try_recv()) is not None:
        msg = bus.decode(sample)
        if isinstance(msg, kind):
            out.append(msg)
    return out


def test_fifty_step_lockstep_exchange(stack) -> None:
    bus, sid = stack
    tid = "svc-50"
    obs_sub = bus.subscribe_fifo(bus.keys.trial(tid, "obs"), capacity=256)
    state_sub = bus.subscribe_fifo(bus.keys.trial(tid, "state"), capacity=256)
    event_sub = bus.subscribe_fifo(bus.keys.trial(tid, "event"), capacity=1024)
    result_sub = bus.subscribe_fifo(bus.keys.trial(tid, "result"))
    reply = _start(bus, sid, TrialSpec(tid, knot="overhand", pattern=2, seed=7, max_steps=50))
    assert reply == {"trial_id": tid, "step": 0}
    cmd_key = bus.keys.trial(tid, "cmd")
    steps, result = [], None
    deadline = time.monotonic() + 240
    while result is None and time.monotonic() < deadline:
        sample = obs_sub.try_recv()
        if sample is not None:
            obs = bus.decode(sample, Observation)
            assert obs is not None and obs.image.shape == (128, 128, 3)
            steps.append(obs.step)
            bus.publish(cmd_key, Command(tid, obs.step, np.asarray(obs.joints)))
            continue
        r = result_sub.try_recv()
        if r is not None:
            result = bus.decode(r, Result)
        else:
            time.sleep(0.002)
    assert result is not None, "no result"
    assert steps == list(range(51))
    assert result.error == "" and result.steps == 50
    assert result.centreline_m.shape[1] == 3 and not result.success  # holding still ties no knot
    states = _drain(state_sub, bus, State)
    assert [s.step for s in states] == list(range(51))
    raw = []
    while (sample := event_sub.try_recv()) is not None:
        raw.append(bus.decode(sample))
    assert isinstance(raw[0], TrialSpec) and raw[0].pattern == 2  # the spec opens the event stream
    names = [e.name for e in raw if isinstance(e, Event)]
    assert names[0] == "initial" and "judge" in names


def test_unanswered_observation_ends_the_trial_as_command_timeout(stack) -> None:
    bus, sid = stack
    tid = "svc-timeout"
    obs_sub = bus.subscribe_fifo(bus.keys.trial(tid, "obs"))
    result_sub = bus.subscribe_fifo(bus.keys.trial(tid, "result"))
    assert _start(bus, sid, TrialSpec(tid, knot="bowknot", seed=1))["step"] == 0
    deadline = time.monotonic() + 60
    result = None
    while result is None and time.monotonic() < deadline:
        sample = result_sub.try_recv()
        result = bus.decode(sample, Result) if sample is not None else None
        time.sleep(0.01)
    assert result is not None and result.reason == "command_timeout" and not result.success
    assert obs_sub.try_recv() is not None


def test_bad_start_requests_get_an_error_and_the_service_lives_on(stack) -> None:
    bus, sid = stack
    key = bus.keys.sim_start(sid)
    bad_spec = list(
        bus.query_json(key, payload=encode(TrialSpec("x", knot="bowknot", pattern=3)), timeout_s=10)
    )
    assert "pattern" in bad_spec[0]["error"]
    garbage = list(bus.query_json(key, payload=b"\x00garbage", timeout_s=10))
    assert "bad TrialSpec" in garbage[0]["error"]
    info = list(bus.query_json(bus.keys.service_info("sim", sid), timeout_s=5))[0]
    assert info["drops"].get("foreign") == 1
    assert json.dumps(info)


def test_realtime_clock_counts_late_commands_as_missed_deadlines(stack) -> None:
    bus, sid = stack
    tid = "svc-rt"
    obs_sub = bus.subscribe_fifo(bus.keys.trial(tid, "obs"), capacity=256)
    result_sub = bus.subscribe_fifo(bus.keys.trial(tid, "result"))
    spec = TrialSpec(tid, knot="overhand", seed=3, clock="realtime", max_steps=10)
    started = time.monotonic()
    assert _start(bus, sid, spec)["step"] == 0
    cmd_key = bus.keys.trial(tid, "cmd")
    result, arrivals = None, []
    deadline = time.monotonic() + 120
    while result is None and time.monotonic() < deadline:
        sample = obs_sub.try_recv()
        if sample is not None:
            obs = bus.decode(sample, Observation)
            arrivals.append(time.monotonic())
            if obs.step in (3, 4):
                time.sleep(0.45)  # two answers late by more than a 0.2 s control period
            bus.publish(cmd_key, Command(tid, obs.step, np.asarray(obs.joints)))
            continue
        r = result_sub.try_recv()
        result = bus.decode(r, Result) if r is not None else None
        time.sleep(0.002)
    assert result is not None and result.error == "" and result.steps == 10
    assert result.missed_deadlines >= 2
    # it ran on the wall clock (step k is due k 0.2 s periods after the start, never earlier), not as
    # fast as the physics can go; a lower bound, so a loaded machine cannot fail it
    assert len(arrivals) >= 10 and arrivals[-1] - started >= (len(arrivals) - 1) * 0.2
