"""Running one trial over the bus: bind a policy replica, start a sim worker, wait for the Result.

What the controller's scheduler does for every trial, and what ``knotlab demo`` does once.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

from knotlab.bus import Bus
from knotlab.codec import encode
from knotlab.messages import Result, TrialSpec


class TrialError(RuntimeError):
    """A trial could not be started or did not finish; the message says which service and why."""


def run_trial_over_bus(
    bus: Bus,
    spec: TrialSpec,
    sim_id: str,
    policy_id: str,
    timeout_s: float = 600.0,
    lost: Callable[[], str | None] | None = None,
) -> Result:
    """Bind ``spec`` on policy replica ``policy_id``, start it on sim worker ``sim_id``, return its Result.

    ``lost()``, polled while waiting for the Result, names a service that has gone (its liveliness
    token lost) or returns None; a name ends the wait with a TrialError at once instead of at the
    timeout."""
    spec = spec.validated()
    keys = bus.keys
    result_sub = bus.subscribe_fifo(keys.trial(spec.trial_id, "result"), 4)
    bound = False
    try:
        # a binding of this trial left by a caller that died (a retried trial) is dropped first
        _close_policy(bus, policy_id, spec.trial_id)
        # the policy listens before the sim's first observation goes out
        opened = list(bus.query_json(keys.policy_open(policy_id), payload=encode(spec), timeout_s=10))
        if not opened or "error" in opened[0]:
            raise TrialError(f"policy {policy_id}: {opened[0]['error'] if opened else 'no answer to open'}")
        bound = True
        started = list(bus.query_json(keys.sim_start(sim_id), payload=encode(spec), timeout_s=60))
        if not started or "error" in started[0]:
            raise TrialError(f"sim {sim_id}: {started[0]['error'] if started else 'no answer to start'}")
        deadline = time.monotonic() + timeout_s
        next_check = 0.0
        while time.monotonic() < deadline:
            if lost is not None and time.monotonic() >= next_check:
                next_check = time.monotonic() + 0.2  # a token's loss takes longer than that to arrive
                gone = lost()
                if gone:
                    raise TrialError(f"trial {spec.trial_id}: lost {gone} while it ran")
            sample = result_sub.try_recv()
            if sample is not None:
                result = bus.decode(sample, Result)
                if result is not None:
                    bound = False  # the policy frees a trial on its Result
                    return result
            time.sleep(0.01)
        raise TrialError(f"trial {spec.trial_id}: no result within {timeout_s:.0f} s")
    finally:
        result_sub.undeclare()
        if bound:  # the trial did not end with a Result: free the replica's slot
            _close_policy(bus, policy_id, spec.trial_id)


def _close_policy(bus: Bus, policy_id: str, trial_id: str) -> None:
    """Free ``trial_id`` on a policy replica (a no-op when it is not bound there)."""
    payload = json.dumps({"trial_id": trial_id}).encode()
    list(bus.query_json(bus.keys.policy_close(policy_id), payload=payload, timeout_s=2))
