"""The live view: the trials being recorded, served on a Foxglove WebSocket (foxglove-sdk's server).

Open ``ws://127.0.0.1:<KNOTLAB_FOXGLOVE_PORT>`` (8765 is the documented choice) in the Foxglove
app. Every running trial has its own channels, ``/<trial id>/<episode topic>`` (for example
``/t-42/observation.images.camera``), with the same schemas as the episode files; a trial's
channels are withdrawn when its file is finished. Live messages are stamped with the wall clock
(the receive or publish time), so the Foxglove timeline runs with the trials as they happen.

Two foxglove-sdk (0.30.3) behaviours that matter to a live view (found chasing a flaky test):

- The server queues a channel's advertisement before it records the channel for that client, so a
  client that subscribes while the recorder thread is preempted in between is refused with a
  ``status`` error ``Unknown channel ID: <id>`` (and no data ever comes on it). A client should
  subscribe again when that id is still advertised; the test client does.
- The SDK hands its Rust log records to Python ``logging`` (taking the GIL) from its server
  threads, one of them while it holds a client's channel lock (the refused subscription above),
  and ``Channel.close()`` waits for that lock while holding the GIL: a subscription refused while a
  trial's channels are withdrawn freezes the process for good (reproduced with the SDK alone). So
  the SDK's records are kept out of Python logging here; the client gets the same errors as status
  messages.
"""

from __future__ import annotations

import logging
import re
import threading

import foxglove

from knotlab.recorder import schemas as sc
from knotlab.recorder.episode import Mirror

DEFAULT_HOST = "127.0.0.1"
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


class LiveView:
    """A Foxglove WebSocket server with one set of channels per running trial."""

    def __init__(self, port: int, host: str = DEFAULT_HOST, name: str = "knotlab-recorder"):
        # the SDK logs nothing at CRITICAL, so no server thread asks for the GIL (see the module doc)
        logging.getLogger("foxglove").setLevel(logging.CRITICAL)
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.host = host
        self._channels: dict[tuple[str, str], foxglove.Channel] = {}
        self._schemas = {
            ch.topic: foxglove.Schema(name=ch.schema_name, encoding=ch.schema_encoding, data=ch.schema_data)
            for ch in sc.CHANNELS
        }
        self._lock = threading.Lock()

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def topic(self, trial_id: str, topic: str) -> str:
        """The live topic of one episode channel of a trial."""
        return f"/{_SAFE.sub('_', trial_id)}/{topic}"

    def sink(self, trial_id: str) -> Mirror:
        """A mirror for :class:`EpisodeWriter` that forwards a trial's records here."""

        def mirror(topic: str, log_time_ns: int, publish_time_ns: int, data: bytes) -> None:
            self.log(trial_id, topic, publish_time_ns, data)

        return mirror

    def log(self, trial_id: str, topic: str, stamp_ns: int, data: bytes) -> None:
        """Send one record of a trial to every subscribed client (nothing to do without clients)."""
        key = (trial_id, topic)
        with self._lock:
            channel = self._channels.get(key)
            if channel is None:
                ch = sc.CHANNEL_BY_TOPIC[topic]
                channel = foxglove.Channel(
                    self.topic(trial_id, topic),
                    schema=self._schemas[topic],
                    message_encoding=ch.message_encoding,
                    context=self.context,
                )
                self._channels[key] = channel
        channel.log(data, log_time=stamp_ns)

    def close_trial(self, trial_id: str) -> None:
        """Withdraw a finished trial's channels."""
        with self._lock:
            for key in [k for k in self._channels if k[0] == trial_id]:
                self._channels.pop(key).close()

    def close(self) -> None:
        with self._lock:
            for channel in self._channels.values():
                channel.close()
            self._channels.clear()
        self.server.stop()
