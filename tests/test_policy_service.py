"""A policy replica over zenoh, driving a real sim process, recorded by a real recorder."""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
import pytest

from knotlab.bus import Bus
from knotlab.codec import encode
from knotlab.config import load_settings
from knotlab.directory import ServiceDirectory
from knotlab.messages import TrialSpec
from knotlab.recorder.episode import EpisodeReader
from knotlab.trial_client import TrialError, run_trial_over_bus

from conftest import PY, Procs, stack_env, wait_until


@pytest.fixture
def stack(tmp_path, procs: Procs):
    env = stack_env(tmp_path, KNOTLAB_COMMAND_TIMEOUT_S="5")
    router = Bus(load_settings(env), service="router", mode="router", connect=[])
    for module in ("knotlab.sim.service", "knotlab.policy.service", "knotlab.recorder.service"):
        procs.start([PY, "-m", module], env)
    bus = Bus(load_settings(env), service="client")
    directory = ServiceDirectory(bus)
    assert directory.wait_for(lambda live: {s.kind for s in live} >= {"sim", "policy", "recorder"}, 40)
    yield bus, directory, tmp_path / "data"
    directory.close()
    bus.close()
    router.close()


def test_a_short_trial_runs_over_the_bus_and_is_recorded(stack) -> None:
    bus, directory, data = stack
    sim, policy = directory.live("sim")[0].sid, directory.live("policy")[0].sid
    spec = TrialSpec("pol-short", knot="overhand", pattern=3, seed=101, max_steps=6, policy="handcrafted")
    result = run_trial_over_bus(bus, spec, sim, policy, timeout_s=120)
    assert result.steps == 6 and result.error == "" and not result.success
    info = list(bus.query_json(bus.keys.service_info("policy", policy)))[0]
    assert wait_until(
        lambda: list(bus.query_json(bus.keys.service_info("policy", policy)))[0]["load"] == 0, 5
    )
    assert info["capacity"] == 4
    assert wait_until(lambda: list((data / "episodes").glob("*pol-short*.mcap")), 10)
    time.sleep(1.0)
    path = next((data / "episodes").glob("*pol-short*.mcap"))
    assert wait_until(lambda: EpisodeReader(path).status == "complete", 10)
    with EpisodeReader(path) as reader:
        assert reader.spec.pattern == 3 and reader.result.steps == 6
        # the policy answers every observation, the last one (after step 6) too, though the sim has stopped
        assert reader.counts["action"] >= 6 and reader.counts["policy.step"] >= 6
        assert reader.counts["observation.images.camera"] == 7


def test_open_and_close_refuse_bad_requests(stack) -> None:
    bus, directory, _ = stack
    sim, policy = directory.live("sim")[0].sid, directory.live("policy")[0].sid
    key = bus.keys.policy_open(policy)
    assert (
        "unknown policy"
        in list(bus.query_json(key, payload=encode(TrialSpec("a", policy="magic"))))[0]["error"]
    )
    assert "bad TrialSpec" in list(bus.query_json(key, payload=b"nonsense"))[0]["error"]
    assert (
        "pattern"
        in list(bus.query_json(key, payload=encode(TrialSpec("b", knot="bowknot", pattern=1))))[0]["error"]
    )
    ok = list(bus.query_json(key, payload=encode(TrialSpec("c", policy="handcrafted"))))[0]
    assert ok == {"trial_id": "c", "policy": "handcrafted", "model_id": "handcrafted"}
    again = list(bus.query_json(key, payload=encode(TrialSpec("c", policy="handcrafted"))))[0]
    assert "already bound" in again["error"]
    close = bus.keys.policy_close(policy)
    assert list(bus.query_json(close, payload=json.dumps({"trial_id": "c"}).encode()))[0] == {"closed": True}
    assert list(bus.query_json(close, payload=json.dumps({"trial_id": "c"}).encode()))[0] == {"closed": False}
    assert "error" in list(bus.query_json(close, payload=b"{}"))[0]
    # a learned trial whose checkpoint folder is not there is refused at bind, naming it
    with pytest.raises(TrialError, match="policy cae-lstm, model 'no-such-model': .*config.json is missing"):
        run_trial_over_bus(
            bus, TrialSpec("d", policy="cae-lstm", model="no-such-model"), sim, policy, timeout_s=10
        )


def test_a_trial_over_the_bus_is_the_same_trajectory_as_in_process(stack, tmp_path) -> None:
    """DESIGN.md: the in-process runner and the services, same spec and seed, identical trajectories
    (lockstep): every observation's joints, proximity and camera bytes, and every command."""
    from knotlab.inproc import run_trial
    from knotlab.policy.base import make_policy
    from knotlab.recorder.episode import EpisodeWriter
    from knotlab.sim.world import World

    bus, directory, data = stack
    sim, policy = directory.live("sim")[0].sid, directory.live("policy")[0].sid
    spec = TrialSpec("same-bus", knot="overhand", pattern=2, seed=314, max_steps=8, policy="expert")
    over_bus = run_trial_over_bus(bus, spec, sim, policy, timeout_s=120)
    with EpisodeWriter.create(tmp_path, "same-inproc") as writer:
        in_process = run_trial(World(), make_policy("expert"), replace(spec, trial_id="same-inproc"), writer)
    assert wait_until(lambda: list((data / "episodes").glob("*same-bus*.mcap")), 10)
    bus_file = next((data / "episodes").glob("*same-bus*.mcap"))
    assert wait_until(lambda: EpisodeReader(bus_file).status == "complete", 10)
    with EpisodeReader(bus_file) as a, EpisodeReader(writer.path) as b:
        sa, sb = list(a.steps()), list(b.steps())
    assert len(sa) == len(sb) == 9 and over_bus.steps == in_process.steps == 8
    for x, y in zip(sa, sb, strict=True):
        assert x.step == y.step and np.array_equal(x.joints, y.joints) and x.proximity == y.proximity
        assert np.array_equal(x.image, y.image)
    for x, y in zip(sa[:-1], sb[:-1], strict=True):
        assert np.array_equal(x.targets, y.targets)
    # the one difference: a replica also answers the last observation (it cannot know that the
    # sim stops there); in-process, the loop asks for no command after the last step
    assert sb[-1].targets is None and sa[-1].targets is not None
    assert over_bus.knot_found == in_process.knot_found and over_bus.reason == in_process.reason
