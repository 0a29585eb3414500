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
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from knotlab.bus import Bus
from knotlab.directory import ServiceDirectory
from knotlab.logs import get_logger
from knotlab.messages import Result, TrialSpec
from knotlab.trial_client import TrialError, run_trial_over_bus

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
        run_trial: Callable[..., Result] = run_trial_over_bus,
    ):
        self.store, self.bus, self.directory = store, bus, directory
        self.trial_timeout_s = trial_timeout_s
        self.poll_s = poll_s
        self._run_trial = run_trial
        self._lock = threading.Lock()
        self._running: dict[str, Assignment] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ life
    def start(self) -> None:
        recovered = self.store.recover()
        if recovered:
            log.info("requeued trials a previous controller left running", trials=recovered)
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

    # ------------------------------------------------------------------ state
    def running(self) -> list[Assignment]:
        with self._lock:
            return list(self._running.values())

    def _info(self, kind: str, sid: str) -> dict | None:
        """A service's ``info`` reply (load, capacity), or None when it does not answer in time."""
        replies = list(self.bus.query_json(self.bus.keys.service_info(kind, sid), timeout_s=1.0))
        return replies[0] if replies else None

    def _free_pairs(self) -> tuple[list[str], list[str]]:
        """Free sim ids, and policy ids with room, least-loaded first.

        A service's own ``load`` counts as well as what this scheduler gave it: a sim still running
        a trial for someone else (or for a controller that was restarted) is not free."""
        with self._lock:
            busy_sims = {a.sim_id for a in self._running.values()}
            load: dict[str, int] = {}
            for a in self._running.values():
                load[a.policy_id] = load.get(a.policy_id, 0) + 1
        sims = []
        for s in self.directory.live("sim"):
            if s.sid not in busy_sims:
                info = self._info("sim", s.sid)
                if info is not None and int(info.get("load", 0)) == 0:
                    sims.append(s.sid)
        policies = []
        for s in self.directory.live("policy"):
            info = self._info("policy", s.sid)
            if info is None:
                continue
            used = max(load.get(s.sid, 0), int(info.get("load", 0)))
            if used < max(1, int(info.get("capacity", 1))):
                load[s.sid] = used
                policies.append(s.sid)
        return sims, sorted(policies, key=lambda pid: (load.get(pid, 0), pid))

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
        """Start as many queued trials as there are free sim workers and policy slots; returns how many."""
        started = 0
        while not self._stop.is_set() and self.store.queued():
            sims, policies = self._free_pairs()
            if not sims or not policies:
                break
            spec = self.store.claim(sims[0], policies[0])
            if spec is None:
                break
            assignment = Assignment(spec.trial_id, sims[0], policies[0], time.time())
            with self._lock:
                self._running[spec.trial_id] = assignment
            threading.Thread(
                target=self._run, args=(spec, assignment), name=spec.trial_id, daemon=True
            ).start()
            started += 1
        return started

    def _lost(self, a: Assignment) -> str | None:
        live = {(s.kind, s.sid) for s in self.directory.live()}
        for kind, sid in (("sim", a.sim_id), ("policy", a.policy_id)):
            if (kind, sid) not in live:
                return f"{kind} {sid}"
        return None

    def _run(self, spec: TrialSpec, a: Assignment) -> None:
        try:
            result = self._run_trial(
                self.bus,
                spec,
                a.sim_id,
                a.policy_id,
                timeout_s=self.trial_timeout_s,
                lost=lambda: self._lost(a),
            )
            if result.error:
                state = self.store.fail(spec.trial_id, f"{result.error}: {result.reason}", retry=True)
                log.warning("trial not judged", trial=spec.trial_id, error=result.error, now=state)
            else:
                self.store.finish(spec.trial_id, result)
                log.info("trial judged", trial=spec.trial_id, success=result.success, knot=result.knot_found)
        except TrialError as exc:
            state = self.store.fail(spec.trial_id, str(exc), retry=True)
            log.warning("trial could not run", trial=spec.trial_id, error=str(exc), now=state)
        except Exception as exc:  # never lose the row: record what happened
            self.store.fail(spec.trial_id, f"controller error: {exc!r}", retry=False)
            log.error("trial crashed in the controller", trial=spec.trial_id, error=repr(exc))
        finally:
            with self._lock:
                self._running.pop(spec.trial_id, None)
            self.wake()
