"""The controller's results store and statistics: real SQLite files, no bus."""

from __future__ import annotations

import sqlite3

import pytest

from knotlab.api.stats import markdown, summary
from knotlab.api.store import ResultsStore, RunError, RunRequest
from knotlab.messages import Result


def judged(trial_id: str, success: bool) -> Result:
    return Result(trial_id, success, knot_found="overhand" if success else "none", reason="test", steps=5)


def test_a_run_queues_its_trials_in_order_with_consecutive_seeds(tmp_path) -> None:
    store = ResultsStore(tmp_path / "c.sqlite3")
    run = store.create_run(RunRequest("expert", knot="overhand", rope="white", pattern=2, trials=3, seed=40))
    assert run["run_id"] == "run-0001" and run["states"]["queued"] == 3 and run["pattern"] == 2
    second = store.create_run(RunRequest("handcrafted", knot="bowknot", trials=1))
    assert second["run_id"] == "run-0002" and second["pattern"] is None
    specs = [store.claim("sim-a", "pol-a") for _ in range(4)]
    assert [s.trial_id for s in specs] == ["run-0001-0000", "run-0001-0001", "run-0001-0002", "run-0002-0000"]
    assert [s.seed for s in specs] == [40, 41, 42, 0]
    assert specs[0].rope == "white" and specs[0].pattern == 2 and specs[0].policy == "expert"
    assert specs[3].knot == "bowknot" and specs[3].policy == "handcrafted"
    assert store.claim("sim-a", "pol-a") is None
    row = store.trial("run-0001-0000")
    assert (row.state, row.attempts, row.sim_id, row.policy_id) == ("running", 1, "sim-a", "pol-a")


def test_bad_requests_name_the_field() -> None:
    for request, field in (
        (RunRequest("expert", knot="granny"), "knot"),
        (RunRequest("expert", rope="purple"), "rope"),
        (RunRequest("expert", knot="bowknot", pattern=2), "pattern"),
        (RunRequest("expert", pattern=4), "pattern"),
        (RunRequest("expert", trials=0), "trials"),
        (RunRequest("expert", seed=-1), "seed"),
        (RunRequest(""), "policy"),
        (RunRequest("magic"), "policy"),
        (RunRequest("expert", clock="sundial"), "clock"),
        (RunRequest("expert", model="exp1"), "model: only for policy cae-lstm"),
        (RunRequest("handcrafted", model="default"), "model: only for policy cae-lstm"),
        (RunRequest("cae-lstm", model=""), "model: must not be empty"),
        (RunRequest("cae-lstm", model="../exp1"), "model: expected a checkpoint folder name"),
        (RunRequest("cae-lstm", model="models/exp1"), "model: expected a checkpoint folder name"),
    ):
        with pytest.raises(RunError, match=field):
            request.template()


def test_errors_are_retried_then_counted_apart_from_failures(tmp_path) -> None:
    store = ResultsStore(tmp_path / "c.sqlite3", max_attempts=2)
    store.create_run(RunRequest("expert", trials=3))
    a, b, c = (store.claim("s", "p") for _ in range(3))
    store.finish(a.trial_id, judged(a.trial_id, True))
    store.finish(b.trial_id, judged(b.trial_id, False))
    assert store.fail(c.trial_id, "lost sim s", retry=True) == "queued"  # attempt 1 of 2
    again = store.claim("s2", "p")
    assert again.trial_id == c.trial_id and store.trial(c.trial_id).attempts == 2
    assert store.fail(c.trial_id, "lost sim s2", retry=True) == "error"  # no attempts left
    row = store.trial(c.trial_id)
    assert row.state == "error" and row.error == "lost sim s2"
    (cond,) = summary(store.condition_counts())["conditions"]
    assert (cond["judged"], cond["successes"], cond["errors"], cond["pending"]) == (2, 1, 1, 0)
    assert cond["rate"] == 0.5


def test_a_restart_loses_nothing_and_reruns_what_was_running(tmp_path) -> None:
    path = tmp_path / "c.sqlite3"
    store = ResultsStore(path)
    store.create_run(RunRequest("expert", trials=3))
    first = store.claim("s", "p")
    store.finish(first.trial_id, judged(first.trial_id, True))
    interrupted = store.claim("s", "p")
    del store  # the controller dies here: no close, the connection is just dropped
    again = ResultsStore(path)
    assert again.recover() == 1
    assert again.trial(first.trial_id).state == "done" and again.trial(first.trial_id).success is True
    row = again.trial(interrupted.trial_id)
    assert row.state == "queued" and row.sim_id is None and row.attempts == 0  # not the trial's fault
    assert [again.claim("s", "p").trial_id for _ in range(2)] == [interrupted.trial_id, "run-0001-0002"]
    assert again.run("run-0001")["states"] == {
        "queued": 0,
        "running": 2,
        "done": 1,
        "error": 0,
        "cancelled": 0,
    }


def test_cancel_stops_queued_trials_only(tmp_path) -> None:
    store = ResultsStore(tmp_path / "c.sqlite3")
    store.create_run(RunRequest("expert", trials=3))
    running = store.claim("s", "p")
    assert store.cancel_run("run-0001") == 2
    assert store.claim("s", "p") is None
    store.finish(running.trial_id, judged(running.trial_id, False))
    run = store.run("run-0001")
    assert run["cancelled"] and run["finished"] and run["states"]["cancelled"] == 2
    with pytest.raises(RunError, match="no run"):
        store.run("run-9999")


def test_a_store_of_another_schema_is_refused_by_name(tmp_path) -> None:
    path = tmp_path / "c.sqlite3"
    ResultsStore(path).close()
    with sqlite3.connect(path) as db:
        db.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    with pytest.raises(RuntimeError, match="schema 99"):
        ResultsStore(path)


def test_stats_lay_out_the_papers_tables_with_wilson_intervals(tmp_path) -> None:
    store = ResultsStore(tmp_path / "c.sqlite3")
    store.create_run(RunRequest("cae-lstm", knot="overhand", pattern=2, trials=20))
    store.create_run(RunRequest("cae-lstm", knot="bowknot", rope="white", trials=2))
    for i in range(20):
        spec = store.claim("s", "p")
        store.finish(spec.trial_id, judged(spec.trial_id, i != 7))  # 19 of 20, as the paper's best cells
    s = summary(store.condition_counts())
    (row,) = s["table_iii"]["rows"]
    cell = row["overhand pattern 2"]
    assert (cell["successes"], cell["judged"]) == (19, 20) and row["overhand pattern 1"] is None
    assert cell["ci95"] == pytest.approx([0.7639, 0.9911], abs=1e-4)  # Wilson, z = 1.96
    bow = next(r for r in s["table_ii"]["rows"] if r["rope"] == "white")["bowknot"]
    assert (bow["judged"], bow["pending"]) == (0, 2)
    text = markdown(store.condition_counts())
    assert "95.0% (19/20) [76.4-99.1]" in text and "2 pending" in text
    assert s["totals"] == {"judged": 20, "successes": 19, "errors": 0, "pending": 2}


def test_the_model_and_the_record_flag_travel_in_the_template_to_every_trial(tmp_path) -> None:
    store = ResultsStore(tmp_path / "c.sqlite3")
    learned = store.create_run(RunRequest("cae-lstm", trials=1))
    named = store.create_run(RunRequest("cae-lstm", model="exp2", trials=1, record=False))
    store.create_run(RunRequest("expert", trials=1))
    assert (learned["model"], learned["spec"]["model"], learned["record"]) == ("default", "default", True)
    assert (named["model"], named["record"]) == ("exp2", False)
    specs = [store.claim("s", "p") for _ in range(3)]
    assert [(s.policy, s.model, s.record) for s in specs] == [
        ("cae-lstm", "default", True),
        ("cae-lstm", "exp2", False),
        ("expert", "", True),
    ]
    for spec in specs:
        store.finish(spec.trial_id, judged(spec.trial_id, True))
    # two checkpoints of one policy are two conditions, labelled with the model
    labels = sorted(row["policy"] for row in summary(store.condition_counts())["table_ii"]["rows"])
    assert labels == ["cae-lstm (default)", "cae-lstm (exp2)", "expert"]


def test_a_run_is_finished_only_once_its_recordings_are_settled(tmp_path) -> None:
    store = ResultsStore(tmp_path / "c.sqlite3", max_attempts=1)
    store.create_run(RunRequest("expert", trials=3))
    a, b, c = (store.claim("s", "p") for _ in range(3))
    store.finish(a.trial_id, judged(a.trial_id, True), no_recording=None)  # waits for the recorder
    store.finish(b.trial_id, judged(b.trial_id, False), no_recording="the run asked for no recording")
    assert store.fail(c.trial_id, "lost sim s", retry=True, no_recording=None) == "error"
    run = store.run("run-0001")
    assert run["states"]["done"] == 2 and run["states"]["error"] == 1
    assert not run["finished"] and run["recordings_pending"] == 2
    assert [t for t, _, _ in store.pending_recordings()] == [a.trial_id, c.trial_id]
    assert store.set_recording(a.trial_id, "20260101T000000.000Z_run-0001-0000.mcap")
    assert not store.set_recording(b.trial_id, "late.mcap")  # not pending: left as it is
    assert not store.run("run-0001")["finished"]
    store.set_recording(c.trial_id, None, "no recorder answered")
    assert store.run("run-0001")["finished"] and store.runs()[0]["finished"]
    rows = {r.trial_id: r for r in store.trials("run-0001")}
    assert (rows[a.trial_id].recording, rows[a.trial_id].recording_state) == (
        "20260101T000000.000Z_run-0001-0000.mcap",
        "closed",
    )
    assert (rows[b.trial_id].recording, rows[b.trial_id].recording_reason) == (
        None,
        "the run asked for no recording",
    )
    assert (
        rows[c.trial_id].recording_state == "none"
        and rows[c.trial_id].recording_reason == "no recorder answered"
    )


def test_a_version_1_store_is_migrated_in_place(tmp_path) -> None:
    path = tmp_path / "c.sqlite3"
    store = ResultsStore(path)
    store.create_run(RunRequest("expert", trials=2))
    first = store.claim("s", "p")
    store.finish(first.trial_id, judged(first.trial_id, True))
    store.close()
    with sqlite3.connect(path) as db:  # what a version-1 controller left: no recording columns
        for column in ("recording", "recording_state", "recording_reason"):
            db.execute(f"ALTER TABLE trials DROP COLUMN {column}")
        db.execute("UPDATE meta SET value = '1' WHERE key = 'schema_version'")
    again = ResultsStore(path)
    done = again.trial(first.trial_id)
    assert done.state == "done" and done.recording is None and "not tracked" in done.recording_reason
    assert again.claim("s", "p").trial_id == "run-0001-0001"
    with sqlite3.connect(path) as db:
        assert db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0] == "2"
