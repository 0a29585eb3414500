"""knotlab-sim: the simulation service, a thin zenoh adapter over :class:`knotlab.sim.world.World`.

``<ns>/sim/<sid>/start`` takes a TrialSpec frame, resets the world and answers JSON
``{"trial_id", "step"}`` (the first observation's step), or ``{"error": ...}``. The trial then runs
in this service's own thread: it publishes ``obs``, ``state`` and ``event`` on the trial's keys and
follows ``cmd``; at the end it publishes ``result``.

Clocks: ``lockstep`` waits for the Command answering the last observation (a timeout ends the trial
with reason ``command_timeout``); ``realtime`` steps on the wall clock with the newest command it
has, and counts a step whose command came late as a missed deadline.
"""

from __future__ import annotations

import json
import queue
import threading
import time

import zenoh

from knotlab.messages import Command, Event, Observation, Result, TrialSpec
from knotlab.runtime import ServiceRuntime
from knotlab.service_main import run_service

from .episode import CommandTimeout, EpisodeSinks, run_episode

DESCRIPTION = """\
The knotlab simulation service.

Today it announces itself on the bus (liveliness token knot/svc/sim/<id>, info queryable) and
serves knot/sim/<id>/start: a TrialSpec resets the pybullet world, the trial's observations,
privileged state and events go out on knot/trial/<tid>/{obs,state,event}, the policy's commands
come back on knot/trial/<tid>/cmd, and the judged outcome goes out on knot/trial/<tid>/result.
Clocks: lockstep (waits for each command; timeout ends the trial as command_timeout) and realtime
(steps on the wall clock; late commands are counted as missed deadlines)."""


class SimWorker:
    """Runs one trial at a time on one World, driven by the bus."""

    def __init__(self, runtime: ServiceRuntime, command_timeout_s: float | None = None):
        from .world import World  # pybullet loads only in the process that simulates

        self.rt = runtime
        self.bus = runtime.bus
        self.world = World()
        self.command_timeout_s = command_timeout_s or runtime.settings.command_timeout_s
        self._busy = threading.Lock()
        self._starts = self.bus.session.declare_queryable(
            self.bus.keys.sim_start(runtime.sid), zenoh.handlers.FifoChannel(16)
        )
        self._trials: queue.Queue[tuple[TrialSpec, Observation]] = queue.Queue()
        self.missed_deadlines = 0
        runtime.announce()

    def serve(self) -> None:
        """Answer start queries and run the trials they start until the runtime stops."""
        runner = threading.Thread(target=self._run_trials, name="sim-trials", daemon=True)
        runner.start()
        while not self.rt.stopping.is_set():
            query = self._starts.try_recv()
            if query is None:
                time.sleep(0.01)
                continue
            try:
                query.reply(query.key_expr, json.dumps(self._start(query)).encode())
            except zenoh.ZError as exc:
                self.rt.log.warning("start reply failed", error=str(exc))
            finally:
                query.drop()
        runner.join(timeout=1.0)

    def _start(self, query: zenoh.Query) -> dict:
        spec = self.bus.query_spec(query)
        if isinstance(spec, str):
            return {"error": spec}
        if not self._busy.acquire(blocking=False):
            return {"error": "busy: this sim worker is running a trial"}
        self.rt.load = 1  # from here on, info says busy: a scheduler asks before it assigns
        try:
            obs = self.world.reset(spec)
        except Exception as exc:  # a world that cannot be built must not take the service down
            self.rt.load = 0
            self._busy.release()
            self.rt.log.error("reset failed", trial=spec.trial_id, exc_info=True)
            return {"error": f"reset failed: {exc}"}
        self._trials.put((spec, obs))
        return {"trial_id": spec.trial_id, "step": obs.step}

    def _run_trials(self) -> None:
        while not self.rt.stopping.is_set():
            try:
                spec, obs = self._trials.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                self._run_one(spec, obs)
            except Exception:
                self.rt.log.error("trial crashed", trial=spec.trial_id, exc_info=True)
            finally:
                self.rt.load = 0
                self._busy.release()

    def _run_one(self, spec: TrialSpec, first_obs: Observation) -> None:
        keys, bus, tid = self.bus.keys, self.bus, spec.trial_id
        log = self.rt.log.bind(trial=tid)
        cmd_sub = bus.subscribe_fifo(keys.trial(tid, "cmd"), capacity=256)
        obs_key = keys.trial(tid, "obs")
        bus.wait_for_subscribers(obs_key, timeout_s=self.command_timeout_s)
        period_s = 1.0 / spec.control_hz
        latest: dict[str, Command] = {}
        next_deadline = [time.monotonic() + period_s]

        def receive(timeout_s: float) -> Command | None:
            deadline = time.monotonic() + timeout_s
            while True:
                sample = cmd_sub.try_recv()
                if sample is not None:
                    cmd = bus.decode(sample, Command)
                    if cmd is not None and cmd.trial_id == tid:
                        return cmd
                    continue
                if time.monotonic() >= deadline or self.rt.stopping.is_set():
                    return None
                time.sleep(0.0005)

        def lockstep(obs: Observation) -> Command:
            deadline = time.monotonic() + self.command_timeout_s
            while time.monotonic() < deadline:
                cmd = receive(deadline - time.monotonic())
                if cmd is None:
                    break
                if cmd.step == obs.step or cmd.error:
                    return cmd
            raise CommandTimeout

        def realtime(obs: Observation) -> Command:
            wait_s = max(0.0, next_deadline[0] - time.monotonic())
            got = None
            t_end = time.monotonic() + wait_s
            while True:
                cmd = receive(max(0.0, t_end - time.monotonic()))
                if cmd is None:
                    break
                latest["cmd"] = cmd
                if cmd.step == obs.step or cmd.error:
                    got = cmd
                    break
            if got is None:
                self.missed_deadlines += 1
                bus.publish(
                    keys.trial(tid, "event"),
                    Event(tid, obs.step, "warning", "missed_deadline", obs.sim_time_s),
                )
            time.sleep(max(0.0, next_deadline[0] - time.monotonic()))
            next_deadline[0] += period_s
            if got is not None:
                return got
            if "cmd" in latest:
                held = latest["cmd"]
                return Command(tid, obs.step, held.targets, held.done, held.phase)
            if time.monotonic() - (next_deadline[0] - period_s) > self.command_timeout_s:
                raise CommandTimeout
            return Command(tid, obs.step, obs.joints)  # hold still until the policy answers

        sinks = EpisodeSinks(
            observation=lambda m: bus.publish(obs_key, m),
            state=lambda m: bus.publish(keys.trial(tid, "state"), m),
            event=lambda m: bus.publish(keys.trial(tid, "event"), m),
        )
        # the spec goes out first on the event stream: the recorder keeps it as the episode's metadata
        bus.publish(keys.trial(tid, "event"), spec)
        log.info(
            "trial start",
            knot=spec.knot,
            rope=spec.rope,
            pattern=spec.pattern,
            seed=spec.seed,
            clock=spec.clock,
        )
        try:
            result = run_episode(
                self.world,
                spec,
                lockstep if spec.clock == "lockstep" else realtime,
                sinks,
                first_obs=first_obs,
                should_stop=self.rt.stopping.is_set,
            )
        except Exception as exc:
            log.error("trial failed", exc_info=True)
            result = Result(tid, False, reason="sim_error", error=str(exc))
        result.missed_deadlines = self.missed_deadlines
        self.missed_deadlines = 0
        bus.publish(keys.trial(tid, "result"), result)
        log.info(
            "trial end",
            success=result.success,
            reason=result.reason,
            steps=result.steps,
            wall_s=round(result.wall_s, 2),
        )
        cmd_sub.undeclare()
        for topic in ("obs", "state", "event", "result"):
            bus.forget_publisher(keys.trial(tid, topic))


def _serve(runtime: ServiceRuntime) -> None:
    SimWorker(runtime).serve()


def main(argv: list[str] | None = None) -> int:
    return run_service("sim", DESCRIPTION, argv, body=_serve)


if __name__ == "__main__":
    raise SystemExit(main())
