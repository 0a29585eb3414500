"""`knotlab up` as a user runs it: four services, visible to plain zenoh and HTTP, gone on Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import httpx
import zenoh

from conftest import Procs, stack_env, wait_until

REPO = Path(__file__).resolve().parent.parent
KNOTLAB = str(Path(os.sys.executable).parent / "knotlab")


def children_of(pid: int) -> list[int]:
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(entry.name))
    return kids


def alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def status_json(env) -> list[dict]:
    out = subprocess.run([KNOTLAB, "status", "--json"], env=env, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)  # stdout is only the command's output: logs went to stderr


def test_up_status_health_and_clean_sigint(tmp_path, procs: Procs) -> None:
    env = stack_env(tmp_path)
    up = procs.start([KNOTLAB, "up"], env, stderr=subprocess.PIPE, text=True)
    assert wait_until(lambda: len(status_json(env)) == 4, 40, poll_s=0.5), "four services never came up"
    rows = status_json(env)
    assert sorted(r["kind"] for r in rows) == ["api", "policy", "recorder", "sim"]
    assert all(r["version"] == "0.1.0" and r["load"] == 0 for r in rows)

    # a plain zenoh session, not the project's helpers, joins on the documented endpoint
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([env["KNOTLAB_ZENOH_CONNECT"]]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    try:
        # a new peer's first query can come back empty while its routes form (seen in CI under load):
        # ask again until the four tokens answer, as a client of the documented endpoint would
        tokens: list[str] = []

        def four_tokens() -> bool:
            tokens[:] = [
                str(r.ok.key_expr)
                for r in session.liveliness().get(f"{env['KNOTLAB_NS']}/svc/**", timeout=3)
                if r.ok
            ]
            return len(tokens) >= 4

        assert wait_until(four_tokens, 30, poll_s=0.5), f"liveliness tokens seen: {tokens}"
        assert sorted(t.split("/")[2] for t in tokens) == ["api", "policy", "recorder", "sim"]
        info_key = next(t for t in tokens if t.split("/")[2] == "sim") + "/info"
        replies: list[dict] = []

        def sim_info() -> bool:
            replies[:] = [
                json.loads(r.ok.payload.to_bytes()) for r in session.get(info_key, timeout=3) if r.ok
            ]
            return bool(replies)

        assert wait_until(sim_info, 20, poll_s=0.5), f"no answer on {info_key}"
        assert replies[0]["kind"] == "sim"
    finally:
        session.close()

    health = httpx.get(f"http://127.0.0.1:{env['KNOTLAB_API_PORT']}/health", timeout=5)
    assert health.status_code == 200
    assert sorted(s["kind"] for s in health.json()["services"]) == ["api", "policy", "recorder", "sim"]

    kids = children_of(up.pid)
    assert len(kids) == 4
    t0 = time.monotonic()
    up.send_signal(signal.SIGINT)
    up.wait(timeout=10)
    elapsed = time.monotonic() - t0
    assert elapsed < 3.0, f"stack took {elapsed:.2f} s to stop"
    assert up.returncode == 0
    assert not [k for k in kids if alive(k)], "orphaned service processes"
    assert "Traceback" not in up.stderr.read()


def test_kill_9_of_up_leaves_no_orphans(tmp_path, procs: Procs) -> None:
    env = stack_env(tmp_path)
    up = procs.start([KNOTLAB, "up"], env)
    assert wait_until(lambda: len(children_of(up.pid)) == 4, 20)
    kids = children_of(up.pid)
    up.kill()
    up.wait()
    assert wait_until(lambda: not [k for k in kids if alive(k)], 5), "services outlived a killed `knotlab up`"
