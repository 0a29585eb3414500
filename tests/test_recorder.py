"""The recorder between real processes: trials on the bus become MCAP episodes that read back exactly.

A real ``python -m knotlab.recorder.service`` process records what a test process publishes over a
real zenoh router; files are read back with the mcap library's own indexed reader as well as with
knotlab's EpisodeReader. No simulator: trials are synthesised with numpy (tests/recorder_peers.py).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from knotlab.bus import Bus
from knotlab.codec import encode
from knotlab.config import load_settings
from knotlab.messages import Observation
from knotlab.recorder import schemas as sc
from knotlab.recorder.dataset import Dataset
from knotlab.recorder.episode import CorruptEpisodeError, EpisodeReader, EpisodeWriter, inspect_episode
from knotlab.recorder.replay import replay_episode

from conftest import PY, Procs, free_port, stack_env, wait_until
from recorder_peers import FoxgloveClient, publish, spec_of, step_messages, trial_messages, wait_for_recorder

MAGIC = b"\x89MCAP0\r\n"


def start_recorder(procs: Procs, env: dict[str, str], *args: str) -> subprocess.Popen:
    return procs.start([PY, "-m", "knotlab.recorder.service", *args], env)


def episodes(env: dict[str, str]) -> list[Path]:
    return sorted((Path(env["KNOTLAB_DATA"]) / "episodes").glob("*.mcap"))


def finished(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(max(0, path.stat().st_size - len(MAGIC)))
        return path.stat().st_size > 2 * len(MAGIC) and f.read() == MAGIC


def wait_for_episodes(env: dict[str, str], n: int, timeout_s: float = 20.0) -> list[Path]:
    assert wait_until(
        lambda: len(episodes(env)) >= n and all(finished(p) for p in episodes(env)), timeout_s
    ), [(p.name, finished(p)) for p in episodes(env)]
    return episodes(env)


def test_a_trial_is_recorded_with_the_documented_channels_and_reads_back_exactly(env, router, procs) -> None:
    start_recorder(procs, env)
    msgs = trial_messages("t-1", 20, seed=0)
    with Bus(load_settings(env), service="test") as bus:
        wait_for_recorder(bus, ["t-1"])
        # dropped and counted: not a frame, a frame on the wrong stream, a frame of another trial
        bus.publisher(bus.keys.trial("t-1", "obs")).put(b"not a knotlab frame")
        bus.publish(bus.keys.trial("t-1", "cmd"), msgs[2])
        bus.publish(bus.keys.trial("t-1", "obs"), Observation("t-2", 0, 0.0))
        for msg in msgs:
            publish(bus, msg)
        [path] = wait_for_episodes(env, 1)
        found: list[tuple[str, str]] = []
        assert wait_until(lambda: found.extend(bus.live_services("recorder")) or found, 10)
        infos: list[dict] = []

        def written() -> bool:  # the file is closed a moment before the counter moves
            infos[:] = list(bus.query_json(bus.keys.service_info(*found[0])))
            return bool(infos) and infos[0]["episodes_written"] >= 1

        wait_until(written, 10)
        info = infos[0]
    assert info["drops"] == {"foreign": 1, "wrong_topic": 1, "trial_mismatch": 1}
    assert info["episodes_written"] == 1 and info["recording"] == []
    assert re.fullmatch(r"\d{8}T\d{6}\.\d{3}Z_t-1\.mcap", path.name)

    obs = [m for m in msgs if isinstance(m, Observation)]
    with open(path, "rb") as f:  # the mcap library's own indexed reader
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
        assert header.profile == "" and header.library.startswith("knotlab-recorder/")
        layout = {
            c.topic: (
                summary.schemas[c.schema_id].name,
                summary.schemas[c.schema_id].encoding,
                c.message_encoding,
            )
            for c in summary.channels.values()
        }
        assert layout == {
            "observation.images.camera": ("foxglove.RawImage", "protobuf", "protobuf"),
            "observation.state": ("knotlab.JointState", "jsonschema", "json"),
            "observation.proximity": ("knotlab.Proximity", "jsonschema", "json"),
            "action": ("knotlab.Action", "jsonschema", "json"),
            "privileged.state": ("knotlab.PrivilegedState", "jsonschema", "json"),
            "policy.step": ("knotlab.PolicyStep", "jsonschema", "json"),
            "events": ("knotlab.Event", "jsonschema", "json"),
            "result": ("knotlab.Result", "jsonschema", "json"),
        }
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        assert counts == {
            sc.CAMERA: 20,
            sc.STATE: 20,
            sc.PROXIMITY: 20,
            sc.ACTION: 20,
            sc.PRIVILEGED: 20,
            sc.POLICY: 20,
            sc.EVENTS: 2,
            sc.RESULT: 1,
        }
        frames = list(reader.iter_messages(topics=[sc.CAMERA]))
        for (_, _, m), o in zip(frames, obs, strict=True):
            frame = sc.decode_raw_image(m.data)
            assert (frame.width, frame.height, frame.step, frame.encoding, frame.frame_id) == (
                128,
                128,
                384,
                "rgb8",
                "camera",
            )
            assert frame.data == o.image.tobytes()  # byte-identical to what was published
            assert (
                m.log_time == round(o.sim_time_s * 1e9) == frame.stamp_ns and m.publish_time == o.wall_time_ns
            )
        obs_log = {m.sequence: m.log_time for _, _, m in frames}
        for _, _, m in reader.iter_messages(
            topics=[sc.ACTION]
        ):  # a command carries its observation's sim time
            assert m.log_time == obs_log[json.loads(m.data)["step"]]
        state = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=[sc.STATE])]
        assert [s["joints"] for s in state] == [o.joints.tolist() for o in obs]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert json.loads(meta["spec"]["json"]) == sc.spec_dict(spec_of("t-1", 0))
    assert meta["status"]["status"] == "complete" and meta["status"]["step_gaps"] == "0"
    assert meta["model"]["model_id"] == "test-model" and json.loads(meta["result"]["success"]) is True

    with EpisodeReader(path) as ep:
        assert ep.status == "complete" and ep.result.success and ep.spec == spec_of("t-1", 0)
        steps = list(ep.steps())
        assert [s.step for s in steps] == list(range(20))
        assert [s.phase for s in steps[9:11]] == ["initial", "action1"]
        cmds = [m for m in msgs if type(m).__name__ == "Command"]
        assert all(
            np.array_equal(s.targets, c.targets) and np.array_equal(s.image, o.image)
            for s, c, o in zip(steps, cmds, obs, strict=True)
        )


def test_kill_9_mid_trial_keeps_all_but_the_last_second_and_marks_it_incomplete(env, router, procs) -> None:
    rec = start_recorder(procs, env)
    hz, seconds = (
        5,
        4.0,
    )  # the control rate: a chunk (512 KiB) takes longer than 1 s to fill, so the timer flushes
    rng = np.random.default_rng(1)
    with Bus(load_settings(env), service="test") as bus:
        wait_for_recorder(bus, ["k-1"])
        publish(bus, spec_of("k-1"))
        next_t = time.monotonic()
        for k in range(int(hz * seconds)):
            for msg in step_messages("k-1", k, rng):
                publish(bus, msg)
            next_t += 1 / hz
            time.sleep(max(0.0, next_t - time.monotonic()))
        time.sleep(0.1)  # in flight on loopback
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(timeout=5)
    [path] = episodes(env)
    published = int(hz * seconds)
    ep = EpisodeReader(path)
    got = [o.step for o in ep.observations()]
    assert ep.truncated and ep.status == "incomplete" and ep.spec == spec_of("k-1")
    assert got == list(range(len(got)))  # a clean prefix, no holes
    assert published - len(got) <= hz * 1.25, f"lost {published - len(got)} of {published} frames"
    with pytest.raises(CorruptEpisodeError) as err:
        EpisodeReader(path, strict=True)
    assert err.value.recovered == ep.recovered > 0


def test_ten_interleaved_trials_lose_nothing(env, router, procs) -> None:
    start_recorder(procs, env)
    tids = [f"m-{i}" for i in range(10)]
    pub = procs.start(
        [PY, "tests/recorder_peers.py", "pub", "--trials", ",".join(tids), "--steps", "30"],
        env,
        stdout=subprocess.DEVNULL,
    )
    assert pub.wait(timeout=60) == 0
    paths = wait_for_episodes(env, 10)
    assert len(paths) == 10
    seen = set()
    for path in paths:
        with EpisodeReader(path) as ep:
            seen.add(ep.trial_id)
            assert ep.status == "complete", (path.name, ep.status_reason)
            for topic in (sc.CAMERA, sc.STATE, sc.ACTION, sc.PRIVILEGED, sc.POLICY):
                assert [r.sequence for r in ep.records([topic])] == list(range(30)), (path.name, topic)
    assert seen == set(tids)
    ds = Dataset.scan(paths[0].parent)
    assert len(ds) == 10 and len(ds.filter(success=True)) == 5 and len(ds.filter(pattern=1)) == 4
    assert ds.summary() == {"episodes": 10, "success": 5, "complete": 10}


def test_replay_into_a_fresh_namespace_sends_the_same_frames_in_the_same_order(
    env, router, procs, tmp_path
) -> None:
    msgs = trial_messages("r-1", 15, seed=4)
    with EpisodeWriter.create(tmp_path / "eps", "r-1") as writer:
        for msg in msgs:
            writer.write(msg)
    with Bus(load_settings(env), service="test") as bus:
        sub = bus.subscribe_fifo(bus.keys.all_trials("**"), capacity=4096)
        out = subprocess.run(
            [
                PY,
                "-m",
                "knotlab.recorder.replay",
                str(writer.path),
                "--speed",
                "max",
                "--ns",
                env["KNOTLAB_NS"],
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert out.returncode == 0, out.stderr
        got = []
        deadline = time.monotonic() + 10
        while len(got) < len(msgs) and time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.002)
                continue
            got.append((str(sample.key_expr), sample.payload.to_bytes()))
        with EpisodeReader(writer.path) as reader:  # paced: 10x the recorded sim time
            paced = replay_episode(reader, bus, speed=10, wait_for_subscribers_s=0)
        assert paced.messages == len(msgs) and paced.sim_s == pytest.approx(15 * 0.2)  # to the Result
        assert paced.sim_s / 10 <= paced.wall_s < paced.sim_s / 10 + 1.0
    want = [(bus.keys.trial("r-1", sc.BUS_TOPIC[type(m)]), encode(m)) for m in msgs]
    assert [k for k, _ in got] == [k for k, _ in want]
    assert got == want
    assert f"replayed r-1 into {env['KNOTLAB_NS']!r}: {len(msgs)} messages" in out.stdout


def _first_frame(client: FoxgloveClient, topic: str, deadline: float) -> tuple[tuple | None, list[str]]:
    """The first message on ``topic`` over the WebSocket, as ``(channel id, log time, payload)``
    (None at ``deadline``), and what the server said on the way.

    Follows the channel as a viewer must: subscribes to every advertisement of ``topic``, forgets a
    withdrawn one, and subscribes again when the server refuses a channel it still advertises
    (foxglove-sdk 0.30.3 queues an advertisement before it records the channel for the client, so
    a prompt subscription can be refused under load: see knotlab.recorder.live). Reads block
    until ``deadline``: a read timed out inside a frame would lose the frame's start."""
    seen: list[str] = []
    current: int | None = None
    subscribed: set[int] = set()
    while True:
        try:
            kind, body = client.next_message(deadline)
        except TimeoutError:
            return None, seen
        if kind == "data":
            if body[0] in subscribed:
                return body, seen
            continue
        op = body.get("op")
        if op == "advertise":
            for ch in body["channels"]:
                if ch["topic"] == topic:
                    assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == (
                        "protobuf",
                        "foxglove.RawImage",
                        "protobuf",
                    )
                    current = ch["id"]
                    subscribed.add(current)
                    client.subscribe(current)
                    seen.append(f"advertise {current}")
        elif op == "unadvertise" and current in body["channelIds"]:
            seen.append(f"unadvertise {current}")
            current = None
        elif op == "status":
            seen.append(f"status {body.get('message')!r}")
            if current is not None and body.get("message") == f"Unknown channel ID: {current}":
                time.sleep(0.05)  # let the server record the channel it has just advertised
                client.subscribe(current)
                seen.append(f"subscribe again {current}")


def test_foxglove_live_view_streams_the_camera_while_a_trial_runs(tmp_path, procs) -> None:
    port = free_port()
    env = stack_env(tmp_path, KNOTLAB_FOXGLOVE_PORT=str(port))
    router = Bus(load_settings(env), service="router", mode="router", connect=[])
    try:
        start_recorder(procs, env)
        client = None

        def connect() -> bool:
            nonlocal client
            try:
                client = FoxgloveClient("127.0.0.1", port, timeout_s=2)
                return True
            except OSError:
                return False

        assert wait_until(connect, 20, poll_s=0.1)
        images: dict[int, bytes] = {}
        stop = threading.Event()
        with Bus(load_settings(env), service="test") as bus:
            wait_for_recorder(bus, ["live-1"])

            def run_trial() -> None:  # a 20 Hz trial while the viewer below reads
                rng = np.random.default_rng(2)
                publish(bus, spec_of("live-1"))
                for k in range(2000):
                    for msg in step_messages("live-1", k, rng):
                        if isinstance(msg, Observation):
                            images[round(msg.sim_time_s * 1e9)] = msg.image.tobytes()
                        publish(bus, msg)
                    if stop.wait(0.05):
                        return

            trial = threading.Thread(target=run_trial, daemon=True)
            trial.start()
            try:
                got, seen = _first_frame(client, "/live-1/observation.images.camera", time.monotonic() + 60)
            finally:
                stop.set()
                trial.join(10)
        client.close()
        assert got is not None, f"no camera frame over the Foxglove WebSocket in 60 s; the server said {seen}"
        frame = sc.decode_raw_image(got[2])
        assert frame.encoding == "rgb8" and (frame.width, frame.height) == (128, 128)
        assert frame.data == images[frame.stamp_ns]
    finally:
        router.close()


def test_idle_trials_and_sigterm_finish_files_marked_incomplete(env, router, procs) -> None:
    rec = start_recorder(procs, env, "--idle-timeout-s", "1")
    rng = np.random.default_rng(3)
    with Bus(load_settings(env), service="test") as bus:
        wait_for_recorder(bus, ["idle-1", "term-1"])
        for k in range(5):
            for msg in step_messages("idle-1", k, rng):
                publish(bus, msg)
        [idle] = wait_for_episodes(env, 1, timeout_s=10)
        for k in range(5):
            for msg in step_messages("term-1", k, rng):
                publish(bus, msg)
        assert wait_until(lambda: len(episodes(env)) == 2, 10)
        time.sleep(0.3)
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(timeout=5) == 0
    term = next(p for p in episodes(env) if p != idle)
    with EpisodeReader(idle) as a, EpisodeReader(term) as b:
        assert not a.truncated and a.status == "incomplete" and a.status_reason == "idle for 1 s"
        assert not b.truncated and b.status == "incomplete" and b.status_reason == "recorder stopped"
        assert a.counts[sc.CAMERA] == b.counts[sc.CAMERA] == 5 and a.result is None


def _episode(folder: Path, tid: str, steps: int = 10, seed: int = 0, result: bool = True) -> Path:
    with EpisodeWriter.create(folder, tid) as writer:
        for msg in trial_messages(tid, steps, seed=seed, result=result):
            writer.write(msg)
    return writer.path


def test_corrupt_or_truncated_files_give_one_clear_line_and_the_recovered_count(tmp_path) -> None:
    good = _episode(tmp_path, "c-1", steps=40)
    data = good.read_bytes()
    total = EpisodeReader(good).message_count
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    flipped = tmp_path / "flipped.mcap"
    bad = bytearray(data)
    bad[len(data) // 2 : len(data) // 2 + 64] = b"\xff" * 64
    flipped.write_bytes(bytes(bad))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")

    with pytest.raises(CorruptEpisodeError) as err:
        EpisodeReader(cut, strict=True)
    assert 0 < err.value.recovered < total and "recovered" in str(err.value)
    lenient = EpisodeReader(cut)
    assert lenient.status == "incomplete" and lenient.recovered == err.value.recovered
    with pytest.raises(CorruptEpisodeError) as err:
        list(EpisodeReader(flipped).records())
    assert 0 < err.value.recovered < total
    with pytest.raises(CorruptEpisodeError) as err:
        EpisodeReader(junk)
    assert err.value.recovered == 0 and "not an MCAP file" in err.value.reason

    for path, code, needle in [
        (cut, 1, "recovered"),
        (flipped, 1, "damaged chunk"),
        (junk, 2, "not an MCAP file"),
        (tmp_path / "missing.mcap", 2, "No such file"),
    ]:
        out = subprocess.run(
            [PY, "-m", "knotlab.recorder.episode", str(path)], capture_output=True, text=True, timeout=30
        )
        assert out.returncode == code, (path, out.stderr)
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in out.stderr, out.stderr
    assert inspect_episode(good) == 0


def test_inspect_prints_channels_counts_spec_and_result(tmp_path, capsys) -> None:
    path = _episode(tmp_path, "i-1", steps=10)
    assert inspect_episode(path) == 0
    text = capsys.readouterr().out
    assert (
        "status    complete" in text
        and '"trial_id": "i-1"' in text
        and "result    success, knot overhand" in text
    )
    assert re.search(r"observation\.images\.camera\s+foxglove\.RawImage\s+10\n", text)
    assert re.search(r"events\s+knotlab\.Event\s+1\n", text)


def test_dataset_manifest_filters_and_never_overwrites(tmp_path) -> None:
    folder = tmp_path / "ds"
    ds = Dataset.scan(folder)
    assert len(ds) == 0
    fixed_ns = 1_700_000_000_000_000_000
    paths = []
    for seed in range(3):  # same trial id and start time: names must still be unique
        writer = ds.new_writer("d-1", wall_ns=fixed_ns)
        for msg in trial_messages("d-1", 5, seed=seed):
            writer.write(msg)
        paths.append(writer.finish())
        ds.add(writer.path)
    assert len({p.name for p in paths}) == 3
    outside = _episode(tmp_path / "elsewhere", "x-1", steps=5, result=False)
    (folder / outside.name).write_bytes(b"")  # a file of the same name is already there
    entry = ds.add(outside)
    assert entry.file != outside.name and (folder / outside.name).read_bytes() == b""
    ds = Dataset.scan(folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["format"] == "knotlab.dataset/1" and len(manifest["episodes"]) == 5
    by_file = {e["file"]: e for e in manifest["episodes"]}
    for p in paths:
        assert by_file[p.name]["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
        assert by_file[p.name]["spec"]["trial_id"] == "d-1" and by_file[p.name]["outcome"] is not None
    assert by_file[outside.name]["status"] == "corrupt"  # the empty placeholder
    assert by_file[entry.file]["status"] == "incomplete"
    assert len(ds.filter(success=True)) == 2 and len(ds.filter(success=False, status="complete")) == 1
    assert len(ds.filter(pattern=2)) == 1 and len(ds.filter(knot="bowknot")) == 0
    assert [r.trial_id for r in ds.filter(status="complete").readers()] == ["d-1"] * 3
    assert ds.verify() == []
    paths[0].write_bytes(paths[0].read_bytes()[:-10])
    assert ds.verify() == [paths[0].name]


def test_non_finite_values_are_stored_as_null_and_read_back_as_nan(tmp_path) -> None:
    joints = np.arange(14, dtype=np.float64)
    joints[3], joints[5] = np.nan, np.inf
    obs = Observation("n-1", 0, 0.0, joints, 0.5)
    with EpisodeWriter.create(tmp_path, "n-1") as writer:
        writer.write(obs)
    with EpisodeReader(writer.path) as ep:
        [rec] = ep.records([sc.STATE])
        assert json.loads(rec.data)["joints"][3:6] == [None, 4.0, None]  # valid JSON for Foxglove
        [back] = ep.observations()
    assert np.isnan(back.joints[[3, 5]]).all() and np.array_equal(back.joints[:3], joints[:3])
    assert ep.status == "incomplete" and ep.status_reason == "no result"
