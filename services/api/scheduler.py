"""The controller's scheduler: queued trials onto free sim workers and policy replicas, over the bus.

Zenoh does not spread queries across replicas by itself, so the scheduler assigns every trial to one
sim worker and one policy replica explicitly (DESIGN.md section 3): from the liveliness tokens it
sees (:class:`ServiceDirectory`), a sim that runs nothing and the least-loaded policy replica with
room (load and capacity from their ``info`` queryables). Each assignment runs in its own thread
(:func:`knotlab.trial_client.run_trial_over_bus`); the judge's Result goes to the store.

What cannot be judged is an *error*, counted apart from failures (DESIGN.md section 8): a service
whose token is lost during the trial, a sim or policy refusing the start, a command timeout, no
Result in time. Such a trial goes back in the queue while it has attempts left
(``ResultsStore.max_attempts``), so a killed replica costs time, not data.

A trial that has ended frees its sim at once; its recording stays ``pending`` until the
:class:`RecordingWatcher` hears from the recorder that the file is closed (or that there is none),
so a run is only called finished once its files are whole.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from knotlab.bus import Bus
from knotlab.directory import ServiceDirectory
from knotlab.logs import get_logger
from knotlab.messages import TrialSpec
from knotlab.trial_client import TrialError, run_trial_over_bus

from .recordings import NO_RECORDER, RECORDING_WAIT_S, RecordingWatcher
from .store import ResultsStore

log = get_logger("api.scheduler")


@dataclass
class Assignment:
    trial_id: str
    sim_id: str
    policy_id: str
    started: float


class Scheduler:
    """Dispatches the store's queued trials until :meth:`stop`; one thread, plus one per trial."""

    def __init__(
        self,
        store: ResultsStore,
        bus: Bus,
        directory: ServiceDirectory,
        trial_timeout_s: float = 900.0,
        poll_s: float = 0.25,
        recording_wait_s: float = RECORDING_WAIT_S,
    ):
        self.store, self.bus, self.directory = store, bus, directory
        self.recordings = RecordingWatcher(store, bus, directory, wait_s=recording_wait_s)
        self.trial_timeout_s = trial_timeout_s
        self.poll_s = poll_s
        self._lock = threading.Lock()
        self._running: dict[str, Assignment] = {}
        self._capacity: dict[str, int] = {}  # policy id -> trials it takes at once (its info)
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ life
    def start(self) -> None:
        recovered = self.store.recover()
        if recovered:
            log.info("requeued trials a previous controller left running", trials=recovered)
        for trial_id, state, started_s in self.store.pending_recordings():
            # ended under a previous controller, its file not yet confirmed: ask again
            self.recordings.track(trial_id, started_s, close=state == "error")
        self.recordings.start()
        self._thread = threading.Thread(target=self._loop, name="scheduler", daemon=True)
        self._thread.start()

    def wake(self) -> None:
        """Dispatch now (a run was just queued) instead of at the next poll."""
        self._wake.set()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop dispatching; trials already running are left to finish or to be recovered."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self.recordings.stop(timeout_s)

    # ------------------------------------------------------------------ state
    def running(self) -> list[Assignment]:
        with self._lock:
            return list(self._running.values())

    def _info(self, kind: str, sid: str) -> dict | None:
        """A service's ``info`` reply (load, capacity), or None when it does not answer in time."""
        replies = list(self.bus.query_json(self.bus.keys.service_info(kind, sid), timeout_s=1.0))
        return replies[0] if replies else None

    def _free_pairs(self) -> tuple[list[str], dict[str, int]]:
        """Free sim ids, and the policy replicas with room with their load.

        A service's own ``load`` counts as well as what this scheduler gave it: a sim still running
        a trial for someone else (or for a controller that was restarted) is not free."""
        with self._lock:
            busy_sims = {a.sim_id for a in self._running.values()}
            given: dict[str, int] = {}
            for a in self._running.values():
                given[a.policy_id] = given.get(a.policy_id, 0) + 1
        sims = []
        for s in self.directory.live("sim"):
            if s.sid not in busy_sims:
                info = self._info("sim", s.sid)
                if info is not None and int(info.get("load", 0)) == 0:
                    sims.append(s.sid)
        policies: dict[str, int] = {}
        for s in self.directory.live("policy"):
            info = self._info("policy", s.sid)
            if info is None:
                continue
            self._capacity[s.sid] = max(1, int(info.get("capacity", 1)))
            used = max(given.get(s.sid, 0), int(info.get("load", 0)))
            if used < self._capacity[s.sid]:
                policies[s.sid] = used
        return sims, policies

    # ------------------------------------------------------------------ dispatch
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.dispatch()
            except Exception as exc:  # a store or bus hiccup must not end scheduling
                log.error("dispatch failed", error=repr(exc))
            self._wake.wait(self.poll_s)
            self._wake.clear()

    def dispatch(self) -> int:
        """Start as many queued trials as there are free sim workers and policy slots; returns how many.
        The services are asked for their load once per dispatch, not once per trial started."""
        if self._stop.is_set() or not self.store.queued():
            return 0
        sims, policies = self._free_pairs()
        started = 0
        for sim in sims:
            if not policies or self._stop.is_set():
                break
            policy = min(policies, key=lambda pid: (policies[pid], pid))
            spec = self.store.claim(sim, policy)
            if spec is None:
                break
            policies[policy] += 1
            if policies[policy] >= self._capacity[policy]:
                del policies[policy]
            assignment = Assignment(spec.trial_id, sim, policy, time.time())
            with self._lock:
                self._running[spec.trial_id] = assignment
            threading.Thread(
                target=self._run, args=(spec, assignment), name=spec.trial_id, daemon=True
            ).start()
            started += 1
        return started

    def _lost(self, a: Assignment) -> str | None:
        for kind, sid in (("sim", a.sim_id), ("policy", a.policy_id)):
            if not self.directory.is_live(kind, sid):
                return f"{kind} {sid}"
        return None

    def _no_recording(self, spec: TrialSpec) -> str | None:
        """Why the trial that just ended has no recording to wait for, or None: wait for it."""
        if not spec.record:
            return "the run asked for no recording (record: false)"
        if not self.recordings.recorders():
            return NO_RECORDER
        return None

    def _failed(self, spec: TrialSpec, a: Assignment, error: str, retry: bool, result: bool) -> str:
        """Store an attempt that was not judged; a trial that stays ``error`` has its file closed.
        ``result``: a Result (with its error) came, so the recorder closes the file by itself."""
        no_recording = self._no_recording(spec)
        state = self.store.fail(spec.trial_id, error, retry=retry, no_recording=no_recording)
        if state == "error" and no_recording is None:
            self.recordings.track(spec.trial_id, a.started, close=not result)
        return state

    def _run(self, spec: TrialSpec, a: Assignment) -> None:
        try:
            result = run_trial_over_bus(
                self.bus,
                spec,
                a.sim_id,
                a.policy_id,
                timeout_s=self.trial_timeout_s,
                lost=lambda: self._lost(a),
            )
            if result.error:
                state = self._failed(spec, a, f"{result.error}: {result.reason}", retry=True, result=True)
                log.warning("trial not judged", trial=spec.trial_id, error=result.error, now=state)
            else:
                no_recording = self._no_recording(spec)
                self.store.finish(spec.trial_id, result, no_recording=no_recording)
                if no_recording is None:
                    self.recordings.track(spec.trial_id, a.started)
                log.info("trial judged", trial=spec.trial_id, success=result.success, knot=result.knot_found)
        except TrialError as exc:
            state = self._failed(spec, a, str(exc), retry=True, result=False)
            log.warning("trial could not run", trial=spec.trial_id, error=str(exc), now=state)
        except Exception as exc:  # never lose the row: record what happened
            self._failed(spec, a, f"controller error: {exc!r}", retry=False, result=False)
            log.error("trial crashed in the controller", trial=spec.trial_id, error=repr(exc))
        finally:
            with self._lock:
                self._running.pop(spec.trial_id, None)
            self.wake()
