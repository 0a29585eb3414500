"""The controller's results store: runs and their trials in SQLite (WAL), so a restart loses nothing.

A *run* is one condition (policy x knot x rope x pattern, plus how trials are run) times N trials
with seeds ``seed, seed+1, ...``. Every trial is a row that moves through

    queued -> running -> done        (the judge's Result is stored whole)
                      -> error       (lost service, timeout: counted apart from failures)
                      -> queued      (retried, while attempts are left)
    queued -> cancelled

A controller that starts on an existing file puts the trials it finds ``running`` back in the queue
(:meth:`ResultsStore.recover`): their services never reported, so they run again.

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

from knotlab.messages import POLICIES, Result, SpecError, TrialSpec

SCHEMA_VERSION = 1
TRIAL_STATES = ("queued", "running", "done", "error", "cancelled")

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
    result TEXT
);
CREATE INDEX IF NOT EXISTS trials_by_state ON trials (state, run_id, idx);
"""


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

    def template(self) -> TrialSpec:
        """The validated TrialSpec every trial of the run copies (raises RunError naming the field)."""
        if self.policy not in POLICIES:
            raise RunError(f"policy: expected one of {POLICIES}, got {self.policy!r}")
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

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_TRIAL_COLUMNS = ", ".join(TrialRow.__dataclass_fields__)


def _trial(row: sqlite3.Row) -> TrialRow:
    data = dict(row)
    if data["success"] is not None:
        data["success"] = bool(data["success"])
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
        elif int(found[0]) != SCHEMA_VERSION:
            raise RuntimeError(
                f"{self.path}: results store schema {found[0]}, this controller reads {SCHEMA_VERSION}; "
                "move the file away or use another KNOTLAB_DATA"
            )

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
            won = self._db.execute(
                "SELECT COUNT(*) FROM trials WHERE run_id = ? AND state = 'done' AND success = 1", (run_id,)
            ).fetchone()[0]
        return _run_summary(row, counts, won)

    def runs(self) -> list[dict[str, Any]]:
        """Every run, newest first."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM runs ORDER BY seq DESC").fetchall()
            counts: dict[str, dict[str, int]] = {}
            for run_id, state, n in self._db.execute(
                "SELECT run_id, state, COUNT(*) FROM trials GROUP BY run_id, state"
            ):
                counts.setdefault(run_id, {})[state] = n
            won = dict(
                self._db.execute(
                    "SELECT run_id, COUNT(*) FROM trials WHERE state = 'done' AND success = 1 GROUP BY run_id"
                ).fetchall()
            )
        return [_run_summary(r, counts.get(r["run_id"], {}), won.get(r["run_id"], 0)) for r in rows]

    def trials(self, run_id: str) -> list[TrialRow]:
        self.run(run_id)  # RunError for an unknown id
        with self._lock:
            rows = self._db.execute(
                f"SELECT {_TRIAL_COLUMNS} FROM trials WHERE run_id = ? ORDER BY idx", (run_id,)
            ).fetchall()
        return [_trial(r) for r in rows]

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
                " attempts = MAX(attempts - 1, 0) WHERE state = 'running'"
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
                " started_s = ?, error = NULL WHERE trial_id = ?",
                (sim_id, policy_id, time.time(), row["trial_id"]),
            )
        template = TrialSpec(**json.loads(row["template"]))
        return replace(template, trial_id=row["trial_id"], seed=row["seed"])

    def finish(self, trial_id: str, result: Result) -> None:
        """Store the judge's Result of a running trial."""
        with self._tx() as db:
            db.execute(
                "UPDATE trials SET state = 'done', finished_s = ?, success = ?, knot_found = ?, reason = ?,"
                " steps = ?, sim_time_s = ?, result = ? WHERE trial_id = ? AND state = 'running'",
                (
                    time.time(),
                    int(result.success),
                    result.knot_found,
                    result.reason,
                    result.steps,
                    result.sim_time_s,
                    json.dumps(_result_record(result)),
                    trial_id,
                ),
            )

    def fail(self, trial_id: str, error: str, retry: bool) -> str:
        """Record that a running trial could not be run (not a judged failure). With ``retry`` and
        attempts left it goes back in the queue; returns the trial's new state."""
        with self._tx() as db:
            row = db.execute("SELECT attempts FROM trials WHERE trial_id = ?", (trial_id,)).fetchone()
            again = retry and row is not None and row["attempts"] < self.max_attempts
            state = "queued" if again else "error"
            db.execute(
                "UPDATE trials SET state = ?, error = ?, finished_s = ?, sim_id = CASE WHEN ? THEN NULL ELSE sim_id END,"
                " policy_id = CASE WHEN ? THEN NULL ELSE policy_id END WHERE trial_id = ? AND state = 'running'",
                (state, error, None if again else time.time(), again, again, trial_id),
            )
        return state

    # ------------------------------------------------------------------ statistics input
    def condition_counts(self) -> list[dict[str, Any]]:
        """Per condition (policy, knot, rope, pattern): judged trials, successes, errors, pending."""
        with self._lock:
            rows = self._db.execute(
                "SELECT r.policy, r.knot, r.rope, r.pattern,"
                " SUM(t.state = 'done') AS judged, SUM(t.state = 'done' AND t.success = 1) AS successes,"
                " SUM(t.state = 'error') AS errors, SUM(t.state IN ('queued', 'running')) AS pending"
                " FROM trials t JOIN runs r ON r.run_id = t.run_id"
                " GROUP BY r.policy, r.knot, r.rope, r.pattern ORDER BY r.policy, r.knot, r.rope, r.pattern"
            ).fetchall()
        return [dict(r) for r in rows]


def _run_summary(row: sqlite3.Row, counts: dict[str, int], won: int) -> dict[str, Any]:
    states = {s: int(counts.get(s, 0)) for s in TRIAL_STATES}
    finished = states["done"] + states["error"] + states["cancelled"]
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
        "states": states,
        "successes": won,
        "finished": finished == row["trials"],
        "spec": json.loads(row["template"]),
    }


def _result_record(result: Result) -> dict[str, Any]:
    """The Result without its centreline array (kept small; the episode file has the rope)."""
    return {f.name: getattr(result, f.name) for f in fields(result) if f.name != "centreline_m"}
