"""The controller as a user drives it: REST calls start runs that real sim and policy processes play
over zenoh; statistics, restarts, lost services, the bearer token and the dashboard in a real browser;
runs that name their model, and the recorder's files served once closed.

Trials are cut short with ``max_steps``: these tests check the plumbing, not knotting success."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from knotlab.bus import Bus
from knotlab.config import load_settings
from knotlab.recorder.episode import EpisodeReader, inspect_episode

from conftest import PY, Procs, free_port, stack_env, untrained_checkpoint, wait_until

SERVICES = {
    "sim": "knotlab.sim.service",
    "policy": "knotlab.policy.service",
    "api": "knotlab.api.service",
    "recorder": "knotlab.recorder.service",
}


class Stack:
    """A router in this process; sim, policy, api (and recorder) processes; an HTTP client on the api."""

    def __init__(self, tmp_path, sims: int = 2, recorder: bool = False, **extra: str):
        self.env = stack_env(tmp_path, KNOTLAB_COMMAND_TIMEOUT_S="5", **extra)
        self.procs = Procs()
        self.router = Bus(load_settings(self.env), service="router", mode="router", connect=[])
        self.sims = [self.start("sim") for _ in range(sims)]
        self.policy = self.start("policy")
        self.recorder = self.start("recorder") if recorder else None
        self.api = self.start("api")
        self.url = f"http://127.0.0.1:{self.env['KNOTLAB_API_PORT']}"
        self.http = httpx.Client(base_url=self.url, timeout=10)
        kinds = ["api", "policy"] + ["recorder"] * recorder + ["sim"] * sims
        assert wait_until(lambda: self.kinds() == kinds, 60, poll_s=0.5), self.kinds()
        self.episodes = Path(self.env["KNOTLAB_DATA"]) / "episodes"

    def start(self, kind: str) -> subprocess.Popen:
        return self.procs.start([PY, "-m", SERVICES[kind]], self.env)

    def kinds(self) -> list[str]:
        try:
            return sorted(s["kind"] for s in self.http.get("/health").json()["services"])
        except httpx.HTTPError:
            return []

    def run(self, run_id: str) -> dict:
        return self.http.get(f"/runs/{run_id}").json()

    def wait_finished(self, run_id: str, timeout_s: float) -> dict:
        assert wait_until(lambda: self.run(run_id).get("finished"), timeout_s, poll_s=0.5), self.run(run_id)
        return self.run(run_id)

    def close(self) -> None:
        self.http.close()
        self.procs.cleanup()
        self.router.close()


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    """A models root: ``tiny`` loads, ``broken`` has both files but cannot load, ``half`` lacks its weights."""
    root = tmp_path_factory.mktemp("models")
    untrained_checkpoint(root / "tiny")
    (root / "broken").mkdir()
    (root / "broken" / "config.json").write_text("{not json")
    (root / "broken" / "model.safetensors").write_bytes(b"\0" * 64)
    (root / "half").mkdir()
    (root / "half" / "config.json").write_text("{}")
    return root


@pytest.fixture(scope="module")
def stack(tmp_path_factory, models: Path) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("controller"), recorder=True, KNOTLAB_MODELS_ROOT=str(models))
    yield s
    s.close()


def test_a_run_started_over_rest_is_spread_over_both_sims_and_tabled(stack: Stack) -> None:
    made = stack.http.post(
        "/runs", json={"policy": "expert", "knot": "overhand", "trials": 4, "max_steps": 2}
    )
    assert made.status_code == 201, made.text
    run_id = made.json()["run_id"]
    run = stack.wait_finished(run_id, 120)
    rows = run["trial_rows"]
    assert [r["state"] for r in rows] == ["done"] * 4 and [r["seed"] for r in rows] == [0, 1, 2, 3]
    assert all(r["steps"] == 2 and r["success"] is False and r["knot_found"] for r in rows)
    sims = {s["id"] for s in stack.http.get("/health").json()["services"] if s["kind"] == "sim"}
    assert {r["sim_id"] for r in rows} == sims  # assigned explicitly, not all to one replica

    stats = stack.http.get("/stats").json()
    (row,) = stats["table_ii"]["rows"]
    cell = row["overhand pattern 1"]
    assert (row["policy"], row["rope"], cell["judged"], cell["successes"], cell["errors"]) == (
        "expert",
        "red-blue",
        4,
        0,
        0,
    )
    assert cell["ci95"][0] == 0.0 and 0.45 < cell["ci95"][1] < 0.55  # Wilson upper bound of 0/4: 0.49
    assert stats["totals"]["judged"] == 4
    text = stack.http.get("/stats", params={"format": "markdown"})
    assert text.headers["content-type"].startswith("text/markdown") and "0.0% (0/4)" in text.text


def test_bad_requests_get_a_422_or_404_naming_what_was_wrong(stack: Stack) -> None:
    for body, named in (
        ({"policy": "expert", "trials": 0}, "trials"),
        ({"policy": "expert", "knot": "granny"}, "knot"),
        ({"policy": "expert", "knot": "bowknot", "pattern": 2}, "pattern"),
        ({"policy": "expert", "pattern": 5}, "pattern"),
        ({"policy": "expert", "colour": "red"}, "colour"),
        ({"knot": "overhand"}, "policy"),
        ({"policy": "magic"}, "policy: expected one of ('expert', 'handcrafted', 'cae-lstm'), got 'magic'"),
        ({"policy": "cae-lstm", "model": "exp9"}, "model: no checkpoint 'exp9' under "),
        ({"policy": "cae-lstm"}, "model: no checkpoint 'default' under "),  # the default model
        ({"policy": "cae-lstm", "model": "half"}, "model: checkpoint 'half' under "),
        ({"policy": "cae-lstm", "model": "half"}, "lacks model.safetensors"),
        ({"policy": "cae-lstm", "model": "../tiny"}, "model: expected a checkpoint folder name"),
        ({"policy": "cae-lstm", "model": "tiny/x"}, "model: expected a checkpoint folder name"),
        ({"policy": "cae-lstm", "model": ".."}, "model: expected a checkpoint folder name"),
        ({"policy": "cae-lstm", "model": ""}, "model: must not be empty"),
        ({"policy": "expert", "model": "tiny"}, "model: only for policy cae-lstm"),
        ({"policy": "handcrafted", "model": "tiny"}, "model: only for policy cae-lstm"),
    ):
        r = stack.http.post("/runs", json=body)
        assert r.status_code == 422 and named in str(r.json()["detail"]), (body, r.text)
    r = stack.http.post("/runs", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422
    for path in ("/runs/run-9999", "/trials/nope/camera.png"):
        assert stack.http.get(path).status_code == 404
    missing = stack.http.get("/trials/run-9999-0000/recording")
    assert missing.status_code == 404 and "no trial 'run-9999-0000'" in missing.json()["detail"]
    assert stack.http.post("/runs/run-9999/cancel").status_code == 404
    assert stack.http.get("/health").status_code == 200  # nothing broke


def test_the_dashboard_shows_services_runs_and_tables_in_a_real_browser(stack: Stack, tmp_path) -> None:
    if not stack.http.get("/runs").json():
        stack.http.post("/runs", json={"policy": "expert", "trials": 1, "max_steps": 1})
    stack.wait_finished(stack.http.get("/runs").json()[-1]["run_id"], 60)
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    assert browser, "chromium not found: `make test` installs it (apt-get install chromium)"
    out = subprocess.run(
        [
            browser,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            f"--user-data-dir={tmp_path / 'chromium'}",
            "--virtual-time-budget=8000",
            "--dump-dom",
            stack.url + "/",
        ],
        capture_output=True,
        text=True,
        timeout=90,
    )
    dom = out.stdout
    assert 'data-ready="1"' in dom, (out.returncode, out.stderr[-2000:], dom[:2000])
    assert "Table II" in dom and "expert" in dom and "red-blue" in dom
    assert dom.count("<td>sim</td>") == 2 and "<td>policy</td>" in dom
    assert 'class="run"' in dom and "0.0% (0/" in dom and 'id="rates"' in dom
    # the run form offers what POST /runs takes: a learned policy's model and the record switch
    assert 'name="model"' in dom and 'name="record"' in dom


def test_the_live_camera_of_a_running_trial_is_served_as_png(stack: Stack) -> None:
    import io

    import numpy as np
    from PIL import Image

    run_id = stack.http.post("/runs", json={"policy": "expert", "trials": 1, "max_steps": 25}).json()[
        "run_id"
    ]
    trial = f"{run_id}-0000"
    assert wait_until(lambda: stack.run(run_id)["states"]["running"] == 1, 60, poll_s=0.2)
    frames = []

    def fetch() -> bool:
        r = stack.http.get(f"/trials/{trial}/camera.png")
        if r.status_code == 200:
            frames.append(r)
        return len(frames) >= 2

    assert wait_until(fetch, 30, poll_s=0.3), "no camera frame while the trial ran"
    assert frames[0].headers["content-type"] == "image/png"
    image = np.asarray(Image.open(io.BytesIO(frames[-1].content)))
    assert image.shape == (128, 128, 3) and image.std() > 5  # a scene, not a blank
    stack.wait_finished(run_id, 120)


def test_a_killed_sim_and_a_killed_controller_lose_no_trial(tmp_path) -> None:
    stack = Stack(tmp_path, sims=2)
    try:
        made = stack.http.post("/runs", json={"policy": "expert", "trials": 4, "max_steps": 12})
        run_id = made.json()["run_id"]
        # a sim worker dies (kill -9) in the middle of a trial: its trial is run again elsewhere
        assert wait_until(lambda: stack.run(run_id)["states"]["running"] == 2, 60, poll_s=0.2)
        victim = next(r for r in stack.run(run_id)["trial_rows"] if r["state"] == "running")
        pids = {p.pid: p for p in stack.sims}
        sim_pid = int(victim["sim_id"].rsplit("-", 1)[1])  # ids are host-pid
        os.killpg(pids[sim_pid].pid, signal.SIGKILL)
        assert wait_until(
            lambda: stack.run(run_id)["trial_rows"][victim["idx"]]["attempts"] == 2, 60, poll_s=0.2
        )
        # the controller itself dies (kill -9) while a trial runs, and is started again on the same data
        assert wait_until(lambda: stack.run(run_id)["states"]["running"] >= 1, 60, poll_s=0.2)
        stack.api.kill()
        stack.api.wait()
        stack.api = stack.start("api")
        assert wait_until(lambda: stack.kinds() == ["api", "policy", "sim"], 60, poll_s=0.5)
        run = stack.wait_finished(run_id, 180)
        rows = run["trial_rows"]
        assert [r["state"] for r in rows] == ["done"] * 4, rows
        assert run["states"]["error"] == 0 and stack.http.get("/stats").json()["totals"]["judged"] == 4
        assert rows[victim["idx"]]["sim_id"] != victim["sim_id"]
        # this stack has no recorder: nothing is waited for, and the trials say why they have no file
        assert all(r["recording"] is None and "no recorder" in r["recording_reason"] for r in rows), rows
        refused = stack.http.get(f"/trials/{rows[0]['trial_id']}/recording")
        assert refused.status_code == 404 and "no recorder on the bus" in refused.json()["detail"]
    finally:
        stack.close()


def test_with_a_token_the_api_refuses_requests_without_it(tmp_path) -> None:
    stack = Stack(tmp_path, sims=0, KNOTLAB_API_TOKEN="s3cret")
    try:
        assert stack.http.get("/health").status_code == 200  # liveness stays open
        refused = stack.http.post("/runs", json={"policy": "expert", "trials": 1})
        assert refused.status_code == 401 and "bearer" in refused.text.lower()
        assert stack.http.get("/stats", headers={"authorization": "Bearer wrong"}).status_code == 401
        ok = stack.http.post(
            "/runs", json={"policy": "expert", "trials": 1}, headers={"authorization": "Bearer s3cret"}
        )
        assert ok.status_code == 201
        # no sim worker: the trial waits in the queue, it is not failed
        time.sleep(1.0)
        run = stack.http.get(
            f"/runs/{ok.json()['run_id']}", headers={"authorization": "Bearer s3cret"}
        ).json()
        assert run["states"]["queued"] == 1
        waiting = stack.http.get(
            f"/trials/{ok.json()['run_id']}-0000/recording", headers={"authorization": "Bearer s3cret"}
        )
        assert waiting.status_code == 404 and "is queued" in waiting.json()["detail"]
    finally:
        stack.close()


def test_knotlab_runs_start_follows_a_run_and_prints_the_tables(stack: Stack) -> None:
    knotlab = str(Path(sys.executable).parent / "knotlab")
    env = {**stack.env, "KNOTLAB_LOG_LEVEL": "warning"}

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([knotlab, *args], env=env, capture_output=True, text=True, timeout=180)

    done = cli(
        "runs", "start", "--policy", "handcrafted", "--pattern", "3", "--trials", "2", "--max-steps", "1"
    )
    assert done.returncode == 0, done.stderr
    assert "queued run-" in done.stdout and "| handcrafted | red-blue |" in done.stdout
    assert "0.0% (0/2)" in done.stdout  # the run's own cell: handcrafted, overhand pattern 3
    listed = cli("runs", "list")
    assert listed.returncode == 0 and "handcrafted" in listed.stdout and "2/2 done" in listed.stdout
    refused = cli("runs", "start", "--knot", "granny")
    assert refused.returncode == 2 and "knot" in refused.stderr and "Traceback" not in refused.stderr
    table = cli("stats")
    assert table.returncode == 0 and "Table III" in table.stdout
    nowhere = subprocess.run(
        [knotlab, "stats"],
        env={**env, "KNOTLAB_API_PORT": str(free_port())},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert nowhere.returncode == 1 and "no controller" in nowhere.stderr


def test_a_finished_run_names_each_trials_closed_recording_and_serves_it(stack: Stack, tmp_path) -> None:
    # one run recorded, one not, side by side on the two sims
    made = stack.http.post("/runs", json={"policy": "expert", "trials": 1, "max_steps": 3})
    quiet = stack.http.post("/runs", json={"policy": "expert", "trials": 1, "max_steps": 3, "record": False})
    assert made.status_code == 201 and made.json()["record"] is True
    assert quiet.status_code == 201 and quiet.json()["spec"]["record"] is False
    run = stack.wait_finished(made.json()["run_id"], 120)
    assert run["recordings_pending"] == 0
    for row in run["trial_rows"]:
        tid = row["trial_id"]
        assert row["state"] == "done" and row["recording_state"] == "closed", row
        assert row["recording"].endswith(f"_{tid}.mcap") and row["recording_reason"] is None
        got = stack.http.get(f"/trials/{tid}/recording")
        assert got.status_code == 200 and got.headers["content-type"] == "application/octet-stream"
        assert row["recording"] in got.headers["content-disposition"]
        path = tmp_path / row["recording"]
        path.write_bytes(got.content)
        assert inspect_episode(path) == 0  # whole when the run said finished: footer, every chunk's CRC
        with EpisodeReader(path) as episode:
            assert (episode.trial_id, episode.status, episode.result.steps) == (tid, "complete", 3)
            assert episode.spec.record is True and episode.spec.seed == row["seed"]

    (row,) = stack.wait_finished(quiet.json()["run_id"], 120)["trial_rows"]
    assert row["state"] == "done" and row["recording"] is None and "record: false" in row["recording_reason"]
    refused = stack.http.get(f"/trials/{row['trial_id']}/recording")
    assert refused.status_code == 404 and "record: false" in refused.json()["detail"]
    time.sleep(0.5)  # the policy's answer to the last observation comes after the Result
    assert not list(stack.episodes.glob(f"*{row['trial_id']}*")), "the recorder wrote a record-false trial"
    (rid,) = [s["id"] for s in stack.http.get("/health").json()["services"] if s["kind"] == "recorder"]
    (info,) = stack.router.query_json(stack.router.keys.service_info("recorder", rid))
    assert info["trials_not_recorded"] == 1 and info["recording"] == []


def test_a_run_names_its_model_and_one_that_cannot_load_ends_only_its_trial(
    stack: Stack, models: Path
) -> None:
    policy_ids = [s["id"] for s in stack.http.get("/health").json()["services"] if s["kind"] == "policy"]
    broken = stack.http.post(
        "/runs", json={"policy": "cae-lstm", "model": "broken", "trials": 1, "max_steps": 2}
    )
    assert broken.status_code == 201 and broken.json()["model"] == "broken"
    (row,) = stack.wait_finished(broken.json()["run_id"], 120)["trial_rows"]
    assert row["state"] == "error" and "model 'broken'" in row["error"], row
    assert "config.json is not JSON" in row["error"] and row["recording"] is None
    # the replica is still the same process, and serves the next trial with the model it names
    assert stack.policy.poll() is None
    learned = stack.http.post(
        "/runs", json={"policy": "cae-lstm", "model": "tiny", "trials": 1, "max_steps": 2}
    )
    (row,) = stack.wait_finished(learned.json()["run_id"], 120)["trial_rows"]
    assert row["state"] == "done" and row["steps"] == 2 and row["policy_id"] in policy_ids, row
    got = stack.http.get(f"/trials/{row['trial_id']}/recording")
    assert got.status_code == 200
    path = models.parent / row["recording"]
    path.write_bytes(got.content)
    with EpisodeReader(path) as episode:
        tiny = json.loads((models / "tiny" / "config.json").read_text())
        assert episode.spec.model == "tiny" and episode.model_id == tiny["model_id"]
        assert episode.counts["policy.step"] >= 2
    table = stack.http.get("/stats").json()["conditions"]
    assert {(c["policy"], c["model"], c["judged"], c["errors"]) for c in table if c["model"]} == {
        ("cae-lstm", "broken", 0, 1),
        ("cae-lstm", "tiny", 1, 0),
    }


def test_stats_answer_markdown_to_an_accept_header_and_format_wins(stack: Stack) -> None:
    text = stack.http.get("/stats", headers={"accept": "text/markdown"})
    assert text.headers["content-type"].startswith("text/markdown") and "### Every condition" in text.text
    assert "| expert |" in text.text
    prefer = stack.http.get("/stats", headers={"accept": "application/json;q=0.5, text/markdown"})
    assert prefer.headers["content-type"].startswith("text/markdown")
    explicit = stack.http.get("/stats", params={"format": "json"}, headers={"accept": "text/markdown"})
    assert explicit.headers["content-type"].startswith("application/json") and "conditions" in explicit.json()
    plain = stack.http.get("/stats", headers={"accept": "*/*"})
    assert plain.headers["content-type"].startswith("application/json")
