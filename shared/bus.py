"""The zenoh bus: sessions from config, publishers that must not lose data, counted drops.

Rules this module follows (from zenoh's own docs and issues): never block or call zenoh inside a
callback (subscribers hand samples to channels that our own threads read); use congestion control
BLOCK on what must not be lost; close sessions explicitly.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import zenoh

from knotlab.codec import DecodeError, decode, encode
from knotlab.config import Settings
from knotlab.keys import Keys
from knotlab.logs import get_logger
from knotlab.messages import SpecError, TrialSpec

T = TypeVar("T")
_LOG_EVERY_S = 60.0
_ZENOH_LOG_INIT = threading.Lock()
_zenoh_log_ready = False


def zenoh_config(
    settings: Settings,
    mode: str | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
) -> zenoh.Config:
    """A zenoh Config for ``settings``: peer on loopback by default, multicast scouting off."""
    mode = mode or settings.zenoh_mode
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    connect = settings.zenoh_connect if connect is None else connect
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen is None:
        # a peer must listen somewhere for other peers to reach it directly; keep it on loopback
        listen = (
            settings.zenoh_listen if mode == "router" else (["tcp/127.0.0.1:0"] if mode == "peer" else [])
        )
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.zenoh_multicast))
    if mode == "router":
        # a stack's router must not go looking for other routers on the machine
        conf.insert_json5("scouting/gossip/enabled", "true")
    return conf


def open_session(settings: Settings, **kwargs: Any) -> zenoh.Session:
    """Open a zenoh session for ``settings`` (see :func:`zenoh_config` for ``kwargs``)."""
    global _zenoh_log_ready
    with _ZENOH_LOG_INIT:
        if not _zenoh_log_ready:
            zenoh.init_log_from_env_or("error")
            _zenoh_log_ready = True
    return zenoh.open(zenoh_config(settings, **kwargs))


class DropCounter:
    """Counts dropped payloads per reason and logs each reason at most once a minute."""

    def __init__(self, service: str):
        self._counts: Counter[str] = Counter()
        self._last_log: dict[str, float] = {}
        self._lock = threading.Lock()
        self._log = get_logger(service)

    def drop(self, reason: str, key: str, detail: str = "") -> None:
        now = time.monotonic()
        with self._lock:
            self._counts[reason] += 1
            count = self._counts[reason]
            due = now - self._last_log.get(reason, -1e9) >= _LOG_EVERY_S
            if due:
                self._last_log[reason] = now
        if due:
            self._log.warning("payload dropped", reason=reason, key=key, detail=detail[:200], total=count)

    def snapshot(self) -> dict[str, int]:
        """Drops so far, by reason."""
        with self._lock:
            return dict(self._counts)


class Bus:
    """A zenoh session bound to one namespace, with typed publish and counted, checked decode."""

    def __init__(self, settings: Settings, service: str = "bus", **session_kwargs: Any):
        self.settings = settings
        self.keys = Keys(settings.ns)
        self.session = open_session(settings, **session_kwargs)
        self.drops = DropCounter(service)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._closed = False

    # publishing
    def publisher(self, key: str, reliable: bool = True) -> zenoh.Publisher:
        """A cached publisher on ``key``; ``reliable`` uses congestion control BLOCK (nothing lost)."""
        pub = self._publishers.get(key)
        if pub is None:
            cc = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
            pub = self.session.declare_publisher(key, congestion_control=cc)
            self._publishers[key] = pub
        return pub

    def publish(self, key: str, msg: Any, reliable: bool = True) -> None:
        """Encode ``msg`` and put it on ``key``."""
        self.publisher(key, reliable).put(encode(msg))

    def wait_for_subscribers(self, key: str, timeout_s: float = 5.0, reliable: bool = True) -> bool:
        """Block until the publisher on ``key`` has a matching subscriber; return whether it has."""
        pub = self.publisher(key, reliable)
        deadline = time.monotonic() + timeout_s
        while not pub.matching_status.matching:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def forget_publisher(self, key: str) -> None:
        """Undeclare the cached publisher of a finished trial's key."""
        pub = self._publishers.pop(key, None)
        if pub is not None:
            pub.undeclare()

    # receiving
    def decode(
        self,
        sample: zenoh.Sample,
        expect: type[T] | None = None,
        dropped: Callable[[str], None] | None = None,
    ) -> T | None:
        """Decode a sample's payload, or count and log why it was dropped and return None (and
        tell ``dropped`` why, for a caller that answers a broken message)."""
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        if len(payload) > self.settings.max_payload_bytes:
            why = f"oversized: {len(payload)} bytes"
            self.drops.drop("oversized", key, f"{len(payload)} bytes")
        else:
            try:
                return decode(payload, expect)
            except DecodeError as exc:
                why = str(exc)
                self.drops.drop(exc.reason, key, why)
        if dropped is not None:
            dropped(why)
        return None

    def query_spec(self, query: zenoh.Query) -> TrialSpec | str:
        """The validated TrialSpec a query carries, or an error text for the reply (a payload that
        is no knotlab frame is also counted as a drop)."""
        if query.payload is None:
            return "the query needs a TrialSpec payload"
        try:
            return decode(query.payload.to_bytes(), TrialSpec).validated()
        except DecodeError as exc:
            self.drops.drop(exc.reason, str(query.key_expr), str(exc))
            return f"bad TrialSpec: {exc}"
        except SpecError as exc:
            return f"bad TrialSpec: {exc}"

    def subscribe_fifo(self, key: str, capacity: int = 1024) -> zenoh.Subscriber:
        """A subscriber whose samples queue in a FIFO channel (read with ``recv``/``try_recv``)."""
        return self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))

    def subscribe_latest(self, key: str) -> zenoh.Subscriber:
        """A subscriber that keeps only the newest sample (a ring channel of 1)."""
        return self.session.declare_subscriber(key, zenoh.handlers.RingChannel(1))

    def query_json(
        self, selector: str, payload: bytes | None = None, timeout_s: float = 2.0
    ) -> Iterator[Any]:
        """Send a query and yield the JSON bodies of the good replies."""
        for reply in self.session.get(selector, payload=payload, timeout=timeout_s):
            if reply.ok is None:
                continue
            try:
                yield json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                self.drops.drop("bad_json", str(reply.ok.key_expr))

    def live_services(self, kind: str | None = None, timeout_s: float = 1.0) -> list[tuple[str, str]]:
        """``(kind, id)`` of every service whose liveliness token is alive now."""
        found: set[tuple[str, str]] = set()
        for reply in self.session.liveliness().get(self.keys.services(kind), timeout=timeout_s):
            if reply.ok is not None:
                parsed = self.keys.parse_service(str(reply.ok.key_expr))
                if parsed:
                    found.add(parsed)
        return sorted(found)

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except zenoh.ZError:
                pass
        self._publishers.clear()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
