"""The controller's results store: runs and their trials in SQLite (WAL), so a restart loses nothing.

A *run* is one condition (policy x knot x rope x pattern, plus how trials are run) times N trials
with seeds ``seed, seed+1, ...``. Every trial is a row that moves through

    queued -> running -> done        (the judge's Result is stored whole)
                      -> error       (lost service, timeout: counted apart from failures)
                      -> queued      (retried, while attempts are left)
    queued -> cancelled

A controller that starts on an existing file puts the trials it finds ``running`` back in the queue
(:meth:`ResultsStore.recover`): their services never reported, so they run again.

A trial that ends (``done``, or ``error`` for good) also has a *recording* state: ``pending`` while
the controller waits for the recorder to say the trial's MCAP file is closed, then ``closed`` (the
file's name in ``recording``) or ``none`` (``recording_reason`` says why). A run is ``finished``
only when every trial has ended and no recording is pending, so a finished run's files are whole.

One connection, serialised by a lock: the scheduler's threads and the HTTP handlers share it.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from knotlab.config import DEFAULT_MODEL
from knotlab.messages import LEARNED_POLICIES, POLICIES, Result, SpecError, TrialSpec

SCHEMA_VERSION = 2
"""1: runs and trials; 2: a trial's recording (a version-1 file is migrated in place when opened)."""
TRIAL_STATES = ("queued", "running", "done", "error", "cancelled")
RECORDING_STATES = ("pending", "closed", "none")

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id TEXT UNIQUE NOT NULL,
    created_s REAL NOT NULL,
    policy TEXT NOT NULL,
    knot TEXT NOT NULL,
    rope TEXT NOT NULL,
    pattern INTEGER,
    trials INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    template TEXT NOT NULL,
    note TEXT NOT NULL DEFAULT '',
    cancelled INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS trials (
    trial_id TEXT PRIMARY KEY,
    run_id TEXT NOT NULL REFERENCES runs(run_id),
    idx INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    state TEXT NOT NULL CHECK (state IN {TRIAL_STATES}),
    attempts INTEGER NOT NULL DEFAULT 0,
    sim_id TEXT,
    policy_id TEXT,
    queued_s REAL NOT NULL,
    started_s REAL,
    finished_s REAL,
    success INTEGER,
    knot_found TEXT,
    reason TEXT,
    steps INTEGER,
    sim_time_s REAL,
    error TEXT,
    result TEXT,
    recording TEXT,
    recording_state TEXT,
    recording_reason TEXT
);
CREATE INDEX IF NOT EXISTS trials_by_state ON trials (state, run_id, idx);
"""
_MIGRATIONS = {
    # version -> the statements that bring a file of that version to the next one
    1: [
        "ALTER TABLE trials ADD COLUMN recording TEXT",
        "ALTER TABLE trials ADD COLUMN recording_state TEXT",
        "ALTER TABLE trials ADD COLUMN recording_reason TEXT",
    ],
}
_NOT_TRACKED = "not tracked: the trial was stored by a controller before recordings were"


class RunError(ValueError):
    """A run request is wrong or names no run; the message says which field or id and why."""


@dataclass(frozen=True)
class RunRequest:
    """What ``POST /runs`` asks for: one condition x ``trials`` trials."""

    policy: str
    knot: str = "overhand"
    rope: str = "red-blue"
    pattern: int | None = None
    trials: int = 20
    seed: int = 0
    randomise: bool = True
    clock: str = "lockstep"
    max_steps: int | None = None
    rope_rgb: list[float] | None = None
    rope_params: dict[str, float] | None = None
    note: str = ""
    model: str | None = None
    record: bool = True

    def template(self) -> TrialSpec:
        """The validated TrialSpec every trial of the run copies (raises RunError naming the field).

        A learned policy's run names its checkpoint folder (``model``, default ``default``); whether
        that folder exists is the controller's check (it knows the models root), not the store's."""
        if self.policy not in POLICIES:
            raise RunError(f"policy: expected one of {POLICIES}, got {self.policy!r}")
        model = self.model
        if model is None:
            model = DEFAULT_MODEL if self.policy in LEARNED_POLICIES else ""
        elif model == "":
            raise RunError("model: must not be empty (a checkpoint folder name under the models root)")
        if not 1 <= self.trials <= 10_000:
            raise RunError(f"trials: expected 1 to 10000, got {self.trials}")
        if self.seed < 0:
            raise RunError(f"seed: expected >= 0, got {self.seed}")
        spec = TrialSpec(
            "template",
            knot=self.knot,
            rope=self.rope,
            pattern=self.pattern,
            seed=self.seed,
            randomise=self.randomise,
            rope_rgb=self.rope_rgb,
            rope_params=dict(self.rope_params or {}),
            clock=self.clock,
            max_steps=self.max_steps,
            policy=self.policy,
            model=model,
            record=self.record,
        )
        try:
            return spec.validated()
        except SpecError as exc:
            raise RunError(str(exc)) from None


@dataclass(frozen=True)
class TrialRow:
    """One trial as stored."""

    trial_id: str
    run_id: str
    idx: int
    seed: int
    state: str
    attempts: int
    sim_id: str | None
    policy_id: str | None
    queued_s: float
    started_s: float | None
    finished_s: float | None
    success: bool | None
    knot_found: str | None
    reason: str | None
    steps: int | None
    sim_time_s: float | None
    error: str | None
    recording: str | None  # the trial's MCAP file name (under KNOTLAB_DATA/episodes), once closed
    recording_state: str | None  # None while the trial has not ended; else one of RECORDING_STATES
    recording_reason: str | None  # why there is no recording

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_TRIAL_COLUMNS = ", ".join(TrialRow.__dataclass_fields__)


def _trial(row: sqlite3.Row) -> TrialRow:
    data = dict(row)
    if data["success"] is not None:
        data["success"] = bool(data["success"])
    if data["recording_state"] is None and data["state"] in ("done", "error", "cancelled"):
        data["recording_state"] = "none"
        data["recording_reason"] = "the trial was cancelled" if data["state"] == "cancelled" else _NOT_TRACKED
    return TrialRow(**data)


class ResultsStore:
    """Runs and trials in one SQLite file (WAL journal, so readers never block the scheduler)."""

    def __init__(self, path: str | Path, max_attempts: int = 3):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.max_attempts = max_attempts
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=30)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        # WAL + NORMAL: a power cut may lose the last commit, never corrupt the file
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute("PRAGMA foreign_keys=ON")
        for statement in _SCHEMA.split(";"):
            if statement.strip():
                self._db.execute(statement)
        found = self._db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        if found is None:
            self._db.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            return
        version = int(found[0])
        if version not in _MIGRATIONS and version != SCHEMA_VERSION:
            raise RuntimeError(
                f"{self.path}: results store schema {found[0]}, this controller reads {SCHEMA_VERSION}; "
                "move the file away or use another KNOTLAB_DATA"
            )
        if version == SCHEMA_VERSION:
            return
        with self._tx() as db:  # an older file is brought up to date in one transaction
            while version in _MIGRATIONS:
                for statement in _MIGRATIONS[version]:
                    db.execute(statement)
                version += 1
            db.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(version),))

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ------------------------------------------------------------------ runs
    def create_run(self, request: RunRequest) -> dict[str, Any]:
        """Store a run and queue its trials; returns the run's summary. Raises RunError on bad input."""
        template = request.template()
        now = time.time()
        with self._tx() as db:
            seq = db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM runs").fetchone()[0]
            run_id = f"run-{seq:04d}"
            db.execute(
                "INSERT INTO runs (seq, run_id, created_s, policy, knot, rope, pattern, trials, seed, template, note)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    seq,
                    run_id,
                    now,
                    template.policy,
                    template.knot,
                    template.rope,
                    template.pattern,
                    request.trials,
                    request.seed,
                    json.dumps(asdict(template)),
                    request.note,
                ),
            )
            db.executemany(
                "INSERT INTO trials (trial_id, run_id, idx, seed, state, queued_s) VALUES (?, ?, ?, ?, 'queued', ?)",
                [(f"{run_id}-{i:04d}", run_id, i, request.seed + i, now) for i in range(request.trials)],
            )
        return self.run(run_id)

    def run(self, run_id: str) -> dict[str, Any]:
        """A run's request and its trial counts by state; RunError when there is no such run."""
        with self._lock:
            row = self._db.execute("SELECT * FROM runs WHERE run_id = ?", (run_id,)).fetchone()
            if row is None:
                raise RunError(f"run_id: no run {run_id!r}")
            counts = dict(
                self._db.execute(
                    "SELECT state, COUNT(*) FROM trials WHERE run_id = ? GROUP BY state", (run_id,)
                ).fetchall()
            )
            won, pending = self._db.execute(
                "SELECT COALESCE(SUM(state = 'done' AND success = 1), 0),"
                " COALESCE(SUM(recording_state = 'pending'), 0) FROM trials WHERE run_id = ?",
                (run_id,),
            ).fetchone()
        return _run_summary(row, counts, won, pending)

    def runs(self) -> list[dict[str, Any]]:
        """Every run, newest first."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM runs ORDER BY seq DESC").fetchall()
            counts: dict[str, dict[str, int]] = {}
            for run_id, state, n in self._db.execute(
                "SELECT run_id, state, COUNT(*) FROM trials GROUP BY run_id, state"
            ):
                counts.setdefault(run_id, {})[state] = n
            won: dict[str, tuple[int, int]] = {
                run_id: (w, p)
                for run_id, w, p in self._db.execute(
                    "SELECT run_id, SUM(state = 'done' AND success = 1), SUM(recording_state = 'pending')"
                    " FROM trials GROUP BY run_id"
                )
            }
        return [_run_summary(r, counts.get(r["run_id"], {}), *won.get(r["run_id"], (0, 0))) for r in rows]

    def trials(self, run_id: str) -> list[TrialRow]:
        self.run(run_id)  # RunError for an unknown id
        with self._lock:
            rows = self._db.execute(
                f"SELECT {_TRIAL_COLUMNS} FROM trials WHERE run_id = ? ORDER BY idx", (run_id,)
            ).fetchall()
        return [_trial(r) for r in rows]

    def results(self, run_id: str) -> dict[str, dict[str, Any]]:
        """The stored Result (without its centreline) of each judged trial of a run, by trial id:
        the judge's readings and tug, for reports."""
        self.run(run_id)
        with self._lock:
            rows = self._db.execute(
                "SELECT trial_id, result FROM trials WHERE run_id = ? AND result IS NOT NULL", (run_id,)
            ).fetchall()
        return {r["trial_id"]: json.loads(r["result"]) for r in rows}

    def trial(self, trial_id: str) -> TrialRow:
        with self._lock:
            row = self._db.execute(
                f"SELECT {_TRIAL_COLUMNS} FROM trials WHERE trial_id = ?", (trial_id,)
            ).fetchone()
        if row is None:
            raise RunError(f"trial_id: no trial {trial_id!r}")
        return _trial(row)

    def cancel_run(self, run_id: str) -> int:
        """Cancel a run's queued trials (running ones finish); returns how many were cancelled."""
        self.run(run_id)
        with self._tx() as db:
            db.execute("UPDATE runs SET cancelled = 1 WHERE run_id = ?", (run_id,))
            cur = db.execute(
                "UPDATE trials SET state = 'cancelled', finished_s = ? WHERE run_id = ? AND state = 'queued'",
                (time.time(), run_id),
            )
            return cur.rowcount

    # ------------------------------------------------------------------ the scheduler's side
    def recover(self) -> int:
        """Put trials left ``running`` by a previous controller back in the queue; returns how many.
        The interrupted attempt does not count against the trial: the controller failed, not it."""
        with self._tx() as db:
            cur = db.execute(
                "UPDATE trials SET state = 'queued', sim_id = NULL, policy_id = NULL, started_s = NULL,"
                " attempts = MAX(attempts - 1, 0), recording = NULL, recording_state = NULL,"
                " recording_reason = NULL WHERE state = 'running'"
            )
            return cur.rowcount

    def queued(self) -> int:
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM trials WHERE state = 'queued'").fetchone()[0]

    def claim(self, sim_id: str, policy_id: str) -> TrialSpec | None:
        """Take the oldest queued trial for ``sim_id`` and ``policy_id``: its TrialSpec, or None."""
        with self._tx() as db:
            row = db.execute(
                "SELECT t.trial_id, t.seed, r.template FROM trials t JOIN runs r ON r.run_id = t.run_id"
                " WHERE t.state = 'queued' ORDER BY r.seq, t.idx LIMIT 1"
            ).fetchone()
            if row is None:
                return None
            db.execute(
                "UPDATE trials SET state = 'running', attempts = attempts + 1, sim_id = ?, policy_id = ?,"
                " started_s = ?, error = NULL, recording = NULL, recording_state = NULL,"
                " recording_reason = NULL WHERE trial_id = ?",
                (sim_id, policy_id, time.time(), row["trial_id"]),
            )
        template = TrialSpec(**json.loads(row["template"]))
        return replace(template, trial_id=row["trial_id"], seed=row["seed"])

    def finish(
        self, trial_id: str, result: Result, no_recording: str | None = "no recording tracked"
    ) -> None:
        """Store the judge's Result of a running trial. Its recording is ``pending`` when
        ``no_recording`` is None (the caller goes on to :meth:`set_recording`), else ``none`` with
        that reason; both in the same commit, so the run never looks finished in between."""
        with self._tx() as db:
            db.execute(
                "UPDATE trials SET state = 'done', finished_s = ?, success = ?, knot_found = ?, reason = ?,"
                " steps = ?, sim_time_s = ?, result = ?, recording_state = ?, recording_reason = ?"
                " WHERE trial_id = ? AND state = 'running'",
                (
                    time.time(),
                    int(result.success),
                    result.knot_found,
                    result.reason,
                    result.steps,
                    result.sim_time_s,
                    json.dumps(_result_record(result)),
                    "pending" if no_recording is None else "none",
                    no_recording,
                    trial_id,
                ),
            )

    def fail(
        self, trial_id: str, error: str, retry: bool, no_recording: str | None = "no recording tracked"
    ) -> str:
        """Record that a running trial could not be run (not a judged failure). With ``retry`` and
        attempts left it goes back in the queue; returns the trial's new state. A trial that stays
        ``error`` gets its recording state as in :meth:`finish`."""
        with self._tx() as db:
            row = db.execute("SELECT attempts FROM trials WHERE trial_id = ?", (trial_id,)).fetchone()
            again = retry and row is not None and row["attempts"] < self.max_attempts
            state = "queued" if again else "error"
            recording = None if again else ("pending" if no_recording is None else "none")
            db.execute(
                "UPDATE trials SET state = ?, error = ?, finished_s = ?, sim_id = CASE WHEN ? THEN NULL ELSE sim_id END,"
                " policy_id = CASE WHEN ? THEN NULL ELSE policy_id END, recording_state = ?,"
                " recording_reason = ? WHERE trial_id = ? AND state = 'running'",
                (
                    state,
                    error,
                    None if again else time.time(),
                    again,
                    again,
                    recording,
                    None if again else no_recording,
                    trial_id,
                ),
            )
        return state

    def set_recording(self, trial_id: str, file: str | None, reason: str | None = None) -> bool:
        """End a pending recording: ``file`` (a name in the episodes folder) is closed, or there is
        none, for ``reason``. Returns False when the trial's recording was not pending."""
        with self._tx() as db:
            cur = db.execute(
                "UPDATE trials SET recording = ?, recording_state = ?, recording_reason = ?"
                " WHERE trial_id = ? AND recording_state = 'pending'",
                (file, "closed" if file else "none", None if file else reason, trial_id),
            )
            return cur.rowcount == 1

    def pending_recordings(self) -> list[tuple[str, str, float | None]]:
        """``(trial_id, state, started_s)`` of every trial whose recording is still pending."""
        with self._lock:
            rows = self._db.execute(
                "SELECT trial_id, state, started_s FROM trials WHERE recording_state = 'pending' ORDER BY trial_id"
            ).fetchall()
        return [(r["trial_id"], r["state"], r["started_s"]) for r in rows]

    # ------------------------------------------------------------------ statistics input
    def condition_counts(self) -> list[dict[str, Any]]:
        """Per condition (policy and its model, knot, rope, pattern): judged trials, successes,
        errors, pending. Two models of one policy are two conditions."""
        with self._lock:
            rows = self._db.execute(
                "SELECT r.policy, COALESCE(json_extract(r.template, '$.model'), '') AS model,"
                " r.knot, r.rope, r.pattern,"
                " SUM(t.state = 'done') AS judged, SUM(t.state = 'done' AND t.success = 1) AS successes,"
                " SUM(t.state = 'error') AS errors, SUM(t.state IN ('queued', 'running')) AS pending"
                " FROM trials t JOIN runs r ON r.run_id = t.run_id"
                " GROUP BY r.policy, model, r.knot, r.rope, r.pattern"
                " ORDER BY r.policy, model, r.knot, r.rope, r.pattern"
            ).fetchall()
        return [dict(r) for r in rows]


def _run_summary(
    row: sqlite3.Row, counts: dict[str, int], won: int, recordings_pending: int
) -> dict[str, Any]:
    states = {s: int(counts.get(s, 0)) for s in TRIAL_STATES}
    ended = states["done"] + states["error"] + states["cancelled"]
    spec = json.loads(row["template"])
    return {
        "run_id": row["run_id"],
        "created_s": row["created_s"],
        "policy": row["policy"],
        "knot": row["knot"],
        "rope": row["rope"],
        "pattern": row["pattern"],
        "trials": row["trials"],
        "seed": row["seed"],
        "note": row["note"],
        "cancelled": bool(row["cancelled"]),
        "model": spec.get("model", ""),
        "record": spec.get("record", True),
        "states": states,
        "successes": int(won or 0),
        "recordings_pending": int(recordings_pending or 0),
        # every trial ended and every recording closed (or known to be missing)
        "finished": ended == row["trials"] and not recordings_pending,
        "spec": spec,
    }


def _result_record(result: Result) -> dict[str, Any]:
    """The Result without its centreline array (kept small; the episode file has the rope)."""
    return {f.name: getattr(result, f.name) for f in fields(result) if f.name != "centreline_m"}
