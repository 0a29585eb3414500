"""knotlab report: the tables beside the paper's, failure causes, phase times and the hidden-state
PCA, from a real controller store (SQLite) and real recorded episodes (MCAP) of real trials."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from knotlab.api.report import phase_times
from knotlab.api.store import ResultsStore, RunRequest
from knotlab.inproc import run_trial
from knotlab.policy.cae_lstm import CaeLstmPolicy
from knotlab.recorder.episode import EpisodeWriter
from knotlab.sim.world import World

from conftest import untrained_checkpoint

KNOTLAB = str(Path(sys.executable).parent / "knotlab")


@pytest.fixture(scope="module")
def two_trial_store(tmp_path_factory) -> Path:
    """KNOTLAB_DATA holding one run of two short learned trials, stored as the controller does:
    claimed, judged, finished, their recordings closed."""
    data = tmp_path_factory.mktemp("data")
    models = tmp_path_factory.mktemp("models")
    untrained_checkpoint(models / "m")
    store = ResultsStore(data / "controller.sqlite3")
    store.create_run(
        RunRequest(policy="cae-lstm", knot="overhand", pattern=1, trials=2, seed=1000, max_steps=3, model="m")
    )
    world = World()
    try:
        while (spec := store.claim("sim-test", "policy-test")) is not None:
            with EpisodeWriter.create(data / "episodes", spec.trial_id) as writer:
                result = run_trial(world, CaeLstmPolicy(models / "m"), spec, writer)
            store.finish(spec.trial_id, result, no_recording=None)
            store.set_recording(spec.trial_id, writer.path.name)
    finally:
        world.close()
        store.close()
    return data


def test_a_report_of_a_single_two_trial_run_is_self_contained_and_beside_the_paper(
    two_trial_store, tmp_path
) -> None:
    out = tmp_path / "report"
    done = subprocess.run(
        [KNOTLAB, "report", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**_env(), "KNOTLAB_DATA": str(two_trial_store)},
    )
    assert done.returncode == 0, done.stderr
    said = json.loads(done.stdout.strip().splitlines()[-1])
    assert said["runs"] == 1 and said["trials_ended"] == 2 and said["pca_episodes"] == 2
    page = (out / "report.html").read_text()
    # self-contained: figures as data URIs, no script, no external style, image or link
    assert page.count("data:image/png;base64,") >= 2
    assert "<script" not in page and "<link" not in page and not re.search(r"(src|href)=\"(https?:)?//", page)
    md = (out / "report.md").read_text()
    # the paper's rows beside ours, every rate with its Wilson interval
    assert "| paper CAE-LSTM | red-blue | 95.0% (19/20) [76.4-99.1] |" in md
    assert "| paper hand-crafted | red-blue | 23.8% (15/63)" in md
    ours = [line for line in md.splitlines() if line.startswith("| cae-lstm (m) | red-blue |")]
    assert len(ours) == 2 and all(re.search(r"\(\d/2\) \[\d", line) for line in ours), ours
    assert "| cae-lstm (m), overhand p1, red-blue | 2 | 0 |" in md  # the failure causes' row
    for figure in re.findall(r"\]\((report_files/[^)]+)\)", md):
        assert (out / figure).stat().st_size > 1000, figure
    summary = json.loads((out / "report.json").read_text())
    assert summary["pca"]["episodes"] == 2 and summary["timing"][0]["trials"] == 2
    assert summary["timing"][0]["acting (unmarked)"] > 0  # the learned policy marks no phases


def test_a_report_without_a_store_says_where_it_looked(tmp_path) -> None:
    done = subprocess.run(
        [KNOTLAB, "report", "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=120,
        env={**_env(), "KNOTLAB_DATA": str(tmp_path / "empty")},
    )
    assert done.returncode == 2 and "no controller store at" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "r" / "report.html").exists()


def test_phase_times_add_up_the_sim_seconds_between_the_phase_marks() -> None:
    def mark(t: float, name: str) -> dict:
        return {"kind": "phase", "name": name, "sim_time_s": t, "step": int(5 * t), "detail": {}}

    events = [mark(0.0, "initial"), mark(1.0, "action1"), mark(3.0, "action2"), mark(4.5, "action1")]
    events += [{"kind": "grasp", "name": "made", "sim_time_s": 3.2, "step": 16, "detail": {}}]
    events += [mark(6.0, "judge")]
    assert phase_times(events) == {"initial": 1.0, "action1": 3.5, "action2": 1.5}
    assert phase_times([mark(0.0, "initial"), mark(13.2, "judge")]) == {"acting (unmarked)": 13.2}
    assert phase_times([]) == {}


def _env() -> dict[str, str]:
    import os

    return {k: v for k, v in os.environ.items() if not k.startswith("KNOTLAB_")}
