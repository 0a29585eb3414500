"""The controller's side of recordings: a trial's MCAP file is named in the store only once closed.

When a trial ends, the scheduler leaves its recording ``pending`` in the store and hands it to the
:class:`RecordingWatcher`, which asks every recorder on the bus (``<ns>/recorder/*/episode``) about
it until one reports the file closed, or the wait (:data:`RECORDING_WAIT_S` after the trial's end)
runs out; then the store gets the file name, or no file and the reason. A run counts as finished
only when none of its recordings is pending, so every file of a finished run is whole.
"""

from __future__ import annotations

import json
import re
import threading
import time
from dataclasses import dataclass

from knotlab.bus import Bus
from knotlab.directory import ServiceDirectory
from knotlab.logs import get_logger

from .store import ResultsStore

log = get_logger("api.recordings")

RECORDING_WAIT_S = 5.0
"""How long after a trial's end the controller waits for a recorder to close its file."""
NO_RECORDER = "no recorder on the bus when the trial ended"
EPISODE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\.mcap")  # fullmatch only
"""What an episode file is called (knotlab.recorder.episode.episode_filename): one plain name."""


@dataclass
class _Pending:
    trial_id: str
    since_ns: int  # when the trial's attempt began (wall clock): older files are other attempts
    close: bool  # the trial ended without a Result: ask the recorder to finish the file now
    deadline: float  # monotonic
    last_seen: str = ""  # what the recorders said last, for the reason when the wait runs out


class RecordingWatcher:
    """Resolves pending recordings in its own thread (queries must not hold up the scheduler)."""

    def __init__(
        self,
        store: ResultsStore,
        bus: Bus,
        directory: ServiceDirectory,
        wait_s: float = RECORDING_WAIT_S,
        poll_s: float = 0.2,
    ):
        self.store, self.bus, self.directory = store, bus, directory
        self.wait_s, self.poll_s = wait_s, poll_s
        self._lock = threading.Lock()
        self._pending: dict[str, _Pending] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    def recorders(self) -> list[str]:
        """Ids of the recorders whose liveliness tokens are alive."""
        return [s.sid for s in self.directory.live("recorder")]

    def track(self, trial_id: str, started_s: float | None, close: bool = False) -> None:
        """Watch ``trial_id``'s pending recording (its attempt began at ``started_s``, wall clock)."""
        pending = _Pending(trial_id, int((started_s or 0.0) * 1e9), close, time.monotonic() + self.wait_s)
        with self._lock:
            self._pending[trial_id] = pending
        self._wake.set()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="recordings", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop watching; what is still pending is picked up by the next controller (store.pending_recordings)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def pending(self) -> list[str]:
        with self._lock:
            return sorted(self._pending)

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                todo = list(self._pending.values())
            for p in todo:
                if self._stop.is_set():
                    return
                try:
                    self._check(p)
                except Exception as exc:  # a bus or store hiccup: try again at the next poll
                    log.error("recording check failed", trial=p.trial_id, error=repr(exc))
            self._wake.wait(self.poll_s)
            self._wake.clear()

    def _done(self, p: _Pending, file: str | None, reason: str | None = None) -> None:
        self.store.set_recording(p.trial_id, file, reason)
        with self._lock:
            self._pending.pop(p.trial_id, None)
        if file:
            log.info("recording closed", trial=p.trial_id, file=file)
        else:
            log.info("no recording", trial=p.trial_id, reason=reason)

    def _check(self, p: _Pending) -> None:
        """Ask the recorders once; settle ``p`` when one has closed the file, none can, or time is up."""
        if not self.recorders():
            self._done(p, None, NO_RECORDER)
            return
        ask = json.dumps({"trial_id": p.trial_id, "since_ns": p.since_ns, "close": p.close}).encode()
        replies = [
            r
            for r in self.bus.query_json(self.bus.keys.recorder_episodes(), payload=ask, timeout_s=2.0)
            if isinstance(r, dict) and r.get("trial_id") == p.trial_id
        ]
        closed = [
            r for r in replies if r.get("state") == "closed" and EPISODE_NAME.fullmatch(str(r.get("file")))
        ]
        if closed:
            best = next((r for r in closed if r.get("status") == "complete"), closed[0])
            self._done(p, str(best["file"]))
            return
        states = {r.get("state") for r in replies}
        if "open" in states:
            p.last_seen = "open"
        elif "not_recorded" in states:
            self._done(p, None, "the recorder wrote no file: the trial's spec says record false")
            return
        elif p.close and replies:
            # asked to close, having written what it had queued: the recorder has no file of this run
            self._done(p, None, "no recorder has a file of this trial (it ended before it started on a sim)")
            return
        if time.monotonic() >= p.deadline:
            if p.last_seen == "open":
                reason = f"the recorder had not closed the trial's file {self.wait_s:g} s after it ended"
            elif replies:
                reason = f"no recorder had a file of this trial {self.wait_s:g} s after it ended"
            else:
                reason = f"no recorder answered within {self.wait_s:g} s of the trial's end"
            self._done(p, None, reason)
