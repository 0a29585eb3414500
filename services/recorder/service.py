"""knotlab-recorder: writes every trial on the bus to one MCAP file, and shows the running ones live."""

from __future__ import annotations

import argparse
import json
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from knotlab.bus import Bus
from knotlab.config import Settings, settings_or_exit
from knotlab.logs import BoundLogger
from knotlab.messages import Command, Event, Observation, PolicyStep, Result, State, TrialSpec
from knotlab.recorder.episode import FLUSH_INTERVAL_S, EpisodeWriter
from knotlab.runtime import ServiceRuntime

DESCRIPTION = """\
The knotlab recorder service.

Today it subscribes to every trial stream (<ns>/trial/**: obs, cmd, state, policy, event, result)
and writes one MCAP file per trial under KNOTLAB_DATA/episodes/ (<UTC start>_<trial id>.mcap, zstd
chunks flushed every second, spec/model/result/status in metadata). A trial's file is finished when
its Result arrives, or marked incomplete after an idle timeout or on SIGTERM. The sim announces a
trial by publishing its TrialSpec on <ns>/trial/<tid>/event; a trial whose spec says record false
gets no file. The queryable <ns>/recorder/<id>/episode answers {"trial_id": ...} with the trial's
file and whether it is closed yet (the controller asks it before it calls a run finished). With
KNOTLAB_FOXGLOVE_PORT set (8765 is the documented port) it also serves the running trials on a
Foxglove WebSocket on 127.0.0.1. It announces itself on the bus (liveliness token
<ns>/svc/recorder/<id>, info queryable) and stops cleanly on SIGTERM/SIGINT. See docs/recorder.md."""

IDLE_TIMEOUT_S = 30.0
"""A trial that has sent nothing for this long is finished and marked incomplete."""
RESULT_GRACE_S = 0.5
"""After a Result, wait this long for stragglers from other publishers (the policy's last step)."""
LATE_WINDOW_S = 10.0
"""Messages of a finished trial within this window are dropped as late, not opened as a new file."""
REMEMBER_CLOSED = 10_000
"""Closed episodes whose file names the episode queryable still reports (the newest ones)."""
SINCE_SLACK_NS = 1_000_000_000
"""An episode opened this long before the asker's ``since_ns`` still counts (clocks of two hosts)."""
_TICK_S = 0.1
_FIFO_CAPACITY = 2048
_EXPECT: dict[str, tuple[type, ...]] = {
    "obs": (Observation,),
    "cmd": (Command,),
    "state": (State,),
    "policy": (PolicyStep,),
    "event": (Event, TrialSpec),
    "result": (Result,),
}


@dataclass
class _Trial:
    writer: EpisodeWriter
    last_msg: float
    opened_ns: int
    finish_at: float | None = None


class Recorder:
    """Binds :class:`EpisodeWriter` to the bus: one writer per trial id seen on ``<ns>/trial/**``."""

    def __init__(
        self,
        bus: Bus,
        folder: Path,
        log: BoundLogger,
        idle_timeout_s: float = IDLE_TIMEOUT_S,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        result_grace_s: float = RESULT_GRACE_S,
        live: Any = None,
        sid: str = "",
    ):
        self.bus = bus
        self.folder = folder
        self.log = log
        self.idle_timeout_s = idle_timeout_s
        self.flush_interval_s = flush_interval_s
        self.result_grace_s = result_grace_s
        self.live = live
        self.trials: dict[str, _Trial] = {}
        self.finished: dict[str, float] = {}  # trial id -> when (monotonic), for the late window
        # trial id -> its newest closed file (name, status, reason, opened_ns), for the episode queryable
        self.closed: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self.skipped: dict[str, float] = {}  # trial id -> last message (monotonic) of a record-false trial
        self.episodes_written = 0
        self.frames_written = 0
        self.trials_not_recorded = 0
        self._sub = bus.subscribe_fifo(bus.keys.all_trials("**"), capacity=_FIFO_CAPACITY)
        self._episode_key = bus.keys.recorder_episode(sid) if sid else ""
        self._queries = (
            bus.session.declare_queryable(self._episode_key, zenoh.handlers.FifoChannel(64)) if sid else None
        )

    def info(self) -> dict[str, Any]:
        """What the recorder adds to its ``info`` reply (called from the info thread: copies only)."""
        open_trials = list(self.trials.items())
        return {
            "episodes_dir": str(self.folder),
            "recording": sorted(tid for tid, _ in open_trials),
            "episodes_written": self.episodes_written,
            "trials_not_recorded": self.trials_not_recorded,
            "frames_written": self.frames_written + sum(t.writer.frames for _, t in open_trials),
            "live_url": self.live.url if self.live else "",
        }

    # -- the loop -------------------------------------------------------------------------------
    def run(self, stopping: Any, runtime: ServiceRuntime | None = None) -> None:
        """Receive and write until ``stopping`` is set; then drain what is queued and finish every file.

        With ``runtime``, its ``load`` (reported by ``info``) follows the number of open trials."""
        next_tick = time.monotonic()
        while not stopping.is_set():
            sample = self._sub.try_recv()
            if sample is not None:
                self.handle(sample)
            else:
                time.sleep(0.002)
            self.serve_queries()
            now = time.monotonic()
            if now >= next_tick:
                self.tick(now)
                next_tick = now + _TICK_S
                if runtime is not None:
                    runtime.load = len(self.trials)
        self.drain()
        self.close("recorder stopped")

    def drain(self, budget_s: float = 0.5) -> None:
        """Write the samples already queued (for at most ``budget_s``: a flood must not stall a stop)."""
        deadline = time.monotonic() + budget_s
        while time.monotonic() < deadline and (sample := self._sub.try_recv()) is not None:
            self.handle(sample)

    def handle(self, sample: zenoh.Sample) -> None:
        """Decode one sample and write it to its trial's file; bad ones are dropped and counted."""
        key = str(sample.key_expr)
        parsed = self.bus.keys.parse_trial(key)
        if parsed is None:
            self.bus.drops.drop("bad_key", key)
            return
        tid, topic = parsed
        msg = self.bus.decode(sample)
        if msg is None:
            return
        if not isinstance(msg, _EXPECT[topic]):
            self.bus.drops.drop("wrong_topic", key, type(msg).__name__)
            return
        if msg.trial_id != tid:
            self.bus.drops.drop("trial_mismatch", key, msg.trial_id)
            return
        now = time.monotonic()
        if isinstance(msg, TrialSpec) and not msg.record:
            self._not_recording(tid, now)
            return
        if tid in self.skipped:
            if not isinstance(msg, TrialSpec):  # the rest of a trial that asked for no file
                self.skipped[tid] = now
                return
            del self.skipped[tid]  # the trial id starts again, to be recorded this time
        trial = self.trials.get(tid)
        if trial is None:
            done_at = self.finished.get(tid)
            if done_at is not None and now - done_at < LATE_WINDOW_S and not isinstance(msg, TrialSpec):
                self.bus.drops.drop("late_after_finish", key, type(msg).__name__)
                return
            try:
                trial = self._open(tid, now)
            except OSError as exc:
                self.bus.drops.drop("write_error", key, str(exc))
                return
        try:
            if (
                isinstance(msg, TrialSpec)
                and trial.writer.spec is not None
                and sum(trial.writer.counts.values())
            ):
                # the same trial id started again: the old run ends here
                self._finish(tid, "superseded by a new TrialSpec")
                trial = self._open(tid, now)
            trial.writer.write(msg, time.time_ns())
        except OSError as exc:  # disk full, folder gone: count it, keep serving the other trials
            self.bus.drops.drop("write_error", key, str(exc))
            return
        trial.last_msg = now
        if isinstance(msg, Result):
            trial.finish_at = now + self.result_grace_s

    def _not_recording(self, tid: str, now: float) -> None:
        """A TrialSpec that says ``record: false``: no file for this trial (what came before it is
        dropped, an earlier run of the same trial id keeps its file)."""
        trial = self.trials.get(tid)
        if trial is not None:
            if trial.writer.spec is not None:
                self._finish(tid, "superseded by a new TrialSpec")
            else:  # messages that came before this trial's own spec: part of it, not kept
                self.trials.pop(tid)
                trial.writer.abandon()
                trial.writer.path.unlink(missing_ok=True)
                if self.live:
                    self.live.close_trial(tid)
        if tid not in self.skipped:
            self.trials_not_recorded += 1
            self.log.info("not recording", trial=tid, reason="its spec says record false")
        self.skipped[tid] = now
        self.finished.pop(tid, None)

    def _open(self, tid: str, now: float) -> _Trial:
        mirror = self.live.sink(tid) if self.live else None
        writer = EpisodeWriter.create(self.folder, tid, flush_interval_s=self.flush_interval_s, mirror=mirror)
        self.log.info("recording", trial=tid, file=writer.path.name)
        trial = _Trial(writer, now, time.time_ns())
        self.trials[tid] = trial
        self.finished.pop(tid, None)
        return trial

    def tick(self, now: float) -> None:
        """Flush what is due, finish trials whose result grace or idle timeout has passed."""
        for tid, trial in list(self.trials.items()):
            if trial.finish_at is not None and now >= trial.finish_at:
                self._finish(tid, "result")
            elif now - trial.last_msg >= self.idle_timeout_s:
                self._finish(tid, f"idle for {self.idle_timeout_s:g} s")
            else:
                trial.writer.maybe_flush()
        for tid, at in list(self.finished.items()):
            if now - at >= LATE_WINDOW_S:
                del self.finished[tid]
        for tid, at in list(self.skipped.items()):
            if now - at >= self.idle_timeout_s:
                del self.skipped[tid]

    def _finish(self, tid: str, reason: str) -> None:
        trial = self.trials.pop(tid)
        w = trial.writer
        try:
            path = w.finish(reason)
        except OSError as exc:  # what was flushed before stays readable as a truncated file
            self.log.error("episode not finished", trial=tid, file=w.path.name, error=str(exc))
            path = w.path
        self.finished[tid] = time.monotonic()
        self.closed[tid] = {
            "file": path.name,
            "status": "complete" if w.result is not None and w.finished else "incomplete",
            "reason": reason,
            "opened_ns": trial.opened_ns,
        }
        self.closed.move_to_end(tid)
        while len(self.closed) > REMEMBER_CLOSED:
            self.closed.popitem(last=False)
        self.episodes_written += 1
        self.frames_written += w.frames
        if self.live:
            self.live.close_trial(tid)
        result = w.result
        self.log.info(
            "episode written",
            trial=tid,
            file=path.name,
            status="complete" if result else "incomplete",
            reason=reason,
            frames=w.frames,
            messages=sum(w.counts.values()),
            step_gaps=w.step_gaps,
            success=result.success if result else "",
        )

    # -- the episode queryable ------------------------------------------------------------------
    def serve_queries(self) -> None:
        """Answer what has come in on ``<ns>/recorder/<id>/episode`` (in the loop's own thread)."""
        if self._queries is None:
            return
        while (query := self._queries.try_recv()) is not None:
            try:
                body = self._episode_query(query.payload.to_bytes() if query.payload is not None else b"")
                query.reply(self._episode_key, json.dumps(body).encode())
            except zenoh.ZError as exc:
                self.log.warning("episode reply failed", error=str(exc))
            finally:
                query.drop()

    def _episode_query(self, payload: bytes) -> dict[str, Any]:
        try:
            ask = json.loads(payload)
            tid, since_ns, close = str(ask["trial_id"]), int(ask.get("since_ns", 0)), bool(ask.get("close"))
        except (ValueError, KeyError, TypeError):
            return {"error": 'episode needs {"trial_id": ..., "since_ns": ..., "close": ...}'}
        return self.episode(tid, since_ns, close)

    def episode(self, tid: str, since_ns: int = 0, close: bool = False) -> dict[str, Any]:
        """What this recorder has of trial ``tid``'s run that began at ``since_ns`` (wall clock; an
        older file of the same trial id is another run of it): ``state`` is ``open`` (with ``file``),
        ``closed`` (``file``, ``status``, ``reason``), ``not_recorded`` (its spec said record false)
        or ``unknown``. ``close`` finishes an open file now (the trial ended without a Result: no
        more is coming), after writing what is already queued."""
        oldest_ns = since_ns - SINCE_SLACK_NS
        if close:
            self.drain()
        trial = self.trials.get(tid)
        if trial is not None and trial.opened_ns >= oldest_ns:
            if not close:
                return {"trial_id": tid, "state": "open", "file": trial.writer.path.name}
            self._finish(
                tid, "result" if trial.writer.result is not None else "the trial ended without a result"
            )
        done = self.closed.get(tid)
        if done is not None and done["opened_ns"] >= oldest_ns:
            return {"trial_id": tid, "state": "closed", **done}
        if tid in self.skipped:
            return {"trial_id": tid, "state": "not_recorded"}
        return {"trial_id": tid, "state": "unknown"}

    def close(self, reason: str) -> None:
        """Finish every open file (a trial without its Result is marked incomplete)."""
        for tid in list(self.trials):
            self._finish(tid, reason)


def _start_live(settings: Settings, log: BoundLogger) -> Any:
    if not settings.foxglove_port:
        return None
    try:
        from knotlab.recorder.live import LiveView

        live = LiveView(settings.foxglove_port)
    except Exception as exc:  # a taken port must not stop the recording itself
        log.error("foxglove live view not started", port=settings.foxglove_port, error=str(exc))
        return None
    log.info("foxglove live view", url=live.url)
    return live


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="knotlab-recorder",
        description=DESCRIPTION,
        epilog="Configured by KNOTLAB_* environment variables; see docs/config.md.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--idle-timeout-s",
        type=float,
        default=IDLE_TIMEOUT_S,
        help=f"finish a trial that sent nothing for this long, as incomplete (default {IDLE_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--flush-interval-s",
        type=float,
        default=FLUSH_INTERVAL_S,
        help=f"flush each open file at least this often: what a kill -9 can lose (default {FLUSH_INTERVAL_S:g})",
    )
    args = parser.parse_args(argv)
    if args.idle_timeout_s <= 0 or args.flush_interval_s <= 0:
        parser.error("--idle-timeout-s and --flush-interval-s must be positive")
    settings = settings_or_exit()
    holder: dict[str, Recorder] = {}
    with ServiceRuntime(
        "recorder", settings, info_extra=lambda: holder["r"].info() if "r" in holder else {}, announce=False
    ) as rt:
        live = _start_live(settings, rt.log)
        try:
            recorder = Recorder(
                rt.bus,
                settings.data / "episodes",
                rt.log,
                idle_timeout_s=args.idle_timeout_s,
                flush_interval_s=args.flush_interval_s,
                live=live,
                sid=rt.sid,
            )
            holder["r"] = recorder
            rt.announce()  # once its subscriber and queryable are declared
            rt.log.info("recorder up", episodes=str(recorder.folder))
            recorder.run(rt.stopping, rt)
        finally:
            if live is not None:
                live.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
