"""Which services are alive right now, kept current from their liveliness tokens."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import zenoh

from knotlab.bus import Bus


@dataclass(frozen=True)
class LiveService:
    kind: str
    sid: str
    since: float  # wall-clock time the token was first seen, s since the epoch


class ServiceDirectory:
    """Tracks the live services of a namespace; a token's loss removes its service at once."""

    def __init__(self, bus: Bus):
        self._bus = bus
        self._lock = threading.Lock()
        self._live: dict[tuple[str, str], LiveService] = {}
        self._changed = threading.Condition(self._lock)
        # the callback only updates a dict under a lock: no zenoh call, nothing that blocks for long
        self._sub = bus.session.liveliness().declare_subscriber(
            bus.keys.services(), self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        parsed = self._bus.keys.parse_service(str(sample.key_expr))
        if parsed is None:
            return
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.setdefault(parsed, LiveService(parsed[0], parsed[1], time.time()))
            else:
                self._live.pop(parsed, None)
            self._changed.notify_all()

    def live(self, kind: str | None = None) -> list[LiveService]:
        """The live services (of one ``kind``), sorted by kind and id."""
        with self._lock:
            items = [s for s in self._live.values() if kind is None or s.kind == kind]
        return sorted(items, key=lambda s: (s.kind, s.sid))

    def is_live(self, kind: str, sid: str) -> bool:
        """Whether that service's liveliness token is alive now (cheap: one dict look-up)."""
        with self._lock:
            return (kind, sid) in self._live

    def wait_for(self, predicate, timeout_s: float) -> bool:
        """Block until ``predicate(list_of_live)`` holds or ``timeout_s`` passes; return whether it held."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate(list(self._live.values())):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._changed.wait(left)
        return True

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass
