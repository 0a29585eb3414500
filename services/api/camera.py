"""The newest camera frame of every running trial, for the dashboard's live view.

One subscriber on every trial's ``obs`` key with a small ring channel: when the reader falls behind,
old frames are dropped on the controller's side and the sim is never held up (its observations are
published reliably, for the policy and the recorder). Frames of trials not heard from for
``forget_s`` are forgotten.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import zenoh

from knotlab.bus import Bus
from knotlab.messages import Observation


class CameraFeed:
    def __init__(self, bus: Bus, forget_s: float = 30.0):
        self._bus = bus
        self._forget_s = forget_s
        self._lock = threading.Lock()
        self._frames: dict[str, tuple[float, int, np.ndarray]] = {}
        self._sub = bus.session.declare_subscriber(bus.keys.all_trials("obs"), zenoh.handlers.RingChannel(8))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="camera-feed", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            sample = self._sub.try_recv()
            if sample is None:
                time.sleep(0.05)
                continue
            obs = self._bus.decode(sample, Observation)
            if obs is None:
                continue
            now = time.monotonic()
            with self._lock:
                self._frames[obs.trial_id] = (now, obs.step, obs.image)
                for tid in [t for t, (seen, _, _) in self._frames.items() if now - seen > self._forget_s]:
                    del self._frames[tid]

    def latest(self, trial_id: str) -> np.ndarray | None:
        """The newest (128, 128, 3) uint8 frame of ``trial_id``, or None."""
        with self._lock:
            found = self._frames.get(trial_id)
        return None if found is None else found[2]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass
