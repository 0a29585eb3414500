"""The newest camera frame of a running trial, for the dashboard's live view.

Nothing is received until someone asks: the first request for a trial subscribes to that trial's
``obs`` key with a ring channel of one (the newest observation only, so a slow reader never holds
the sim up: its observations are published reliably for the policy and the recorder), and the
subscription is dropped once nobody has asked for ``keep_s``. The first request of a trial finds
no frame yet (404); the dashboard asks again every 2 s.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from knotlab.bus import Bus
from knotlab.messages import Observation


@dataclass
class _Watch:
    sub: zenoh.Subscriber
    asked: float
    frame: np.ndarray | None = None


class CameraFeed:
    def __init__(self, bus: Bus, keep_s: float = 10.0):
        self._bus = bus
        self._keep_s = keep_s
        self._lock = threading.Lock()  # subscribe, read and undeclare under one lock: never concurrently
        self._watches: dict[str, _Watch] = {}

    def latest(self, trial_id: str) -> np.ndarray | None:
        """The newest (128, 128, 3) uint8 frame of ``trial_id`` seen since it was first asked for."""
        now = time.monotonic()
        with self._lock:
            for tid in [
                t for t, w in self._watches.items() if now - w.asked > self._keep_s and t != trial_id
            ]:
                self._undeclare(self._watches.pop(tid))
            watch = self._watches.get(trial_id)
            if watch is None:
                key = self._bus.keys.trial(trial_id, "obs")  # ValueError for an id that is no key chunk
                watch = _Watch(self._bus.session.declare_subscriber(key, zenoh.handlers.RingChannel(1)), now)
                self._watches[trial_id] = watch
            watch.asked = now
            sample = watch.sub.try_recv()
            if sample is not None:
                obs = self._bus.decode(sample, Observation)
                if obs is not None:
                    watch.frame = obs.image
            return watch.frame

    @staticmethod
    def _undeclare(watch: _Watch) -> None:
        try:
            watch.sub.undeclare()
        except zenoh.ZError:
            pass

    def close(self) -> None:
        with self._lock:
            for watch in self._watches.values():
                self._undeclare(watch)
            self._watches.clear()
