"""The controller as a user drives it: REST calls start runs that real sim and policy processes play
over zenoh; statistics, restarts, lost services, the bearer token and the dashboard in a real browser.

Trials are cut short with ``max_steps``: these tests check the plumbing, not knotting success."""

from __future__ import annotations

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

from conftest import PY, Procs, free_port, stack_env, wait_until

SERVICES = {"sim": "knotlab.sim.service", "policy": "knotlab.policy.service", "api": "knotlab.api.service"}


class Stack:
    """A router in this process; sim, policy and api processes; an HTTP client on the api."""

    def __init__(self, tmp_path, sims: int = 2, **extra: str):
        self.env = stack_env(tmp_path, KNOTLAB_COMMAND_TIMEOUT_S="5", **extra)
        self.procs = Procs()
        self.router = Bus(load_settings(self.env), service="router", mode="router", connect=[])
        self.sims = [self.start("sim") for _ in range(sims)]
        self.policy = self.start("policy")
        self.api = self.start("api")
        self.url = f"http://127.0.0.1:{self.env['KNOTLAB_API_PORT']}"
        self.http = httpx.Client(base_url=self.url, timeout=10)
        assert wait_until(lambda: self.kinds() == ["api", "policy"] + ["sim"] * sims, 60, poll_s=0.5), (
            self.kinds()
        )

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
def stack(tmp_path_factory) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("controller"))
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
        ({"policy": "magic"}, "policy"),
    ):
        r = stack.http.post("/runs", json=body)
        assert r.status_code == 422 and named in r.text, (body, r.text)
    r = stack.http.post("/runs", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422
    for path in ("/runs/run-9999", "/trials/nope/camera.png"):
        assert stack.http.get(path).status_code == 404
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
