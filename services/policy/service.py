"""knotlab-policy: one policy replica, a thin zenoh adapter over :class:`knotlab.policy.base.Policy`.

``<ns>/policy/<pid>/open`` takes a TrialSpec frame and binds that trial to a fresh policy instance
on this replica (its own recurrent state); ``close`` takes ``{"trial_id": ...}`` and frees it (a
trial's Result frees it too). For every Observation of a bound trial the replica publishes the
Command answering it, and a PolicyStep (latency, hidden state) on the trial's ``policy`` key. The
expert, the one privileged policy, also reads the trial's ``state`` of the same step.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field

import zenoh

from knotlab.config import settings_or_exit
from knotlab.messages import Command, Observation, PolicyStep, Result, State, TrialSpec
from knotlab.runtime import ServiceRuntime

from .base import Policy, PolicyError, make_policy

DESCRIPTION = """\
The knotlab policy service: one scalable replica.

It announces itself on the bus (liveliness token knot/svc/policy/<id>, info queryable with its
load and capacity) and serves knot/policy/<id>/open (a TrialSpec binds a trial to a fresh policy:
spec.policy names it, default expert; spec.model names a cae-lstm checkpoint folder under
KNOTLAB_MODELS_ROOT, else KNOTLAB_MODEL_DIR is used; each folder is loaded once and shared) and
knot/policy/<id>/close ({"trial_id": ...}). For each
observation of a bound trial (knot/trial/<tid>/obs) it publishes the command on
knot/trial/<tid>/cmd and its latency on knot/trial/<tid>/policy. Policies: expert, handcrafted,
cae-lstm. A trial whose policy or model cannot be built is refused with the reason; the replica
goes on serving."""


@dataclass
class Binding:
    spec: TrialSpec
    policy: Policy
    obs_sub: zenoh.Subscriber
    state_sub: zenoh.Subscriber | None
    result_sub: zenoh.Subscriber
    states: dict[int, State] = field(default_factory=dict)
    pending: list[Observation] = field(default_factory=list)


class PolicyReplica:
    """Serves open/close and answers the observations of every trial bound here."""

    def __init__(self, runtime: ServiceRuntime, capacity: int):
        self.rt, self.bus = runtime, runtime.bus
        self.capacity = capacity
        self.trials: dict[str, Binding] = {}
        keys = self.bus.keys
        self._open = self.bus.session.declare_queryable(
            keys.policy_open(runtime.sid), zenoh.handlers.FifoChannel(16)
        )
        self._close = self.bus.session.declare_queryable(
            keys.policy_close(runtime.sid), zenoh.handlers.FifoChannel(16)
        )
        runtime.announce()

    def _reply(self, query: zenoh.Query, body: dict) -> None:
        try:
            query.reply(query.key_expr, json.dumps(body).encode())
        finally:
            query.drop()

    def _bind(self, query: zenoh.Query) -> dict:
        spec = self.bus.query_spec(query)
        if isinstance(spec, str):
            return {"error": spec}
        if spec.trial_id in self.trials:
            return {"error": f"trial {spec.trial_id} is already bound here"}
        if len(self.trials) >= self.capacity:
            return {"error": f"busy: {len(self.trials)}/{self.capacity} trials"}
        name = spec.policy or "expert"
        settings = self.rt.settings
        # a trial that names its model gets that checkpoint folder; one that names none, the replica's
        model_dir = settings.models_root / spec.model if spec.model else settings.model_dir
        try:
            policy = make_policy(name, model_dir)
            policy.reset(spec)
        except Exception as exc:  # a checkpoint that cannot be loaded ends this trial, not the replica
            what = f"policy {name}" + (f", model {spec.model!r}" if spec.model else "")
            if isinstance(exc, PolicyError):
                self.rt.log.warning(
                    "trial refused", trial=spec.trial_id, model_dir=str(model_dir), error=str(exc)
                )
            else:  # an unexpected failure gets its traceback
                self.rt.log.error(
                    "trial refused", exc_info=True, trial=spec.trial_id, model_dir=str(model_dir)
                )
            return {"error": f"{what}: {exc}"}
        keys, tid = self.bus.keys, spec.trial_id
        self.trials[tid] = Binding(
            spec,
            policy,
            self.bus.subscribe_fifo(keys.trial(tid, "obs"), 256),
            self.bus.subscribe_fifo(keys.trial(tid, "state"), 256) if policy.privileged else None,
            self.bus.subscribe_fifo(keys.trial(tid, "result"), 4),
        )
        self.rt.load = len(self.trials)
        self.rt.log.info("trial bound", trial=tid, policy=policy.name, model_id=policy.model_id)
        return {"trial_id": tid, "policy": policy.name, "model_id": policy.model_id}

    def _unbind(self, tid: str) -> bool:
        binding = self.trials.pop(tid, None)
        if binding is None:
            return False
        for sub in (binding.obs_sub, binding.state_sub, binding.result_sub):
            if sub is not None:
                sub.undeclare()
        for topic in ("cmd", "policy"):
            self.bus.forget_publisher(self.bus.keys.trial(tid, topic))
        self.rt.load = len(self.trials)
        self.rt.log.info("trial freed", trial=tid)
        return True

    def _fail(self, tid: str, step: int, reason: str) -> bool:
        """Answer trial ``tid`` with an error command (its sim ends it, unjudged, with ``reason``)
        and let it go."""
        # no targets: the sim ends the trial on the error without stepping it
        self.bus.publish(self.bus.keys.trial(tid, "cmd"), Command(tid, step, error=reason))
        self.rt.log.warning("trial failed", trial=tid, step=step, reason=reason)
        self._unbind(tid)
        return True

    def _serve_queries(self) -> None:
        while (query := self._open.try_recv()) is not None:
            self._reply(query, self._bind(query))
        while (query := self._close.try_recv()) is not None:
            try:
                tid = json.loads(query.payload.to_bytes())["trial_id"] if query.payload is not None else ""
            except (ValueError, KeyError, TypeError):
                tid = ""
            self._reply(
                query, {"closed": self._unbind(tid)} if tid else {"error": 'close needs {"trial_id": ...}'}
            )

    def _serve_trial(self, tid: str, b: Binding) -> bool:
        """Answer what has arrived for one trial; return whether anything was done."""
        busy = False
        broken: list[str] = []
        while (sample := b.obs_sub.try_recv()) is not None:
            obs = self.bus.decode(sample, Observation, dropped=broken.append)
            if obs is not None and obs.trial_id == tid:
                b.pending.append(obs)
        if broken:
            # an observation this trial's policy cannot be given ends the trial with the reason
            # (the sim takes an error command whatever its step), never the replica
            return self._fail(tid, -1, f"observation dropped: {broken[0]}")
        if b.state_sub is not None:
            while (sample := b.state_sub.try_recv()) is not None:
                state = self.bus.decode(sample, State)
                if state is not None:
                    b.states[state.step] = state
        while b.pending:
            obs = b.pending[0]
            if b.state_sub is not None:
                state = b.states.pop(obs.step, None)
                if state is None:
                    break  # the expert acts on the state of the same step, which follows the obs
                b.policy.observe_state(state)
            b.pending.pop(0)
            t0 = time.perf_counter()
            try:
                cmd = b.policy.act(obs)
            except Exception as exc:  # noqa: BLE001 - one trial's failure, reported to its sim
                self.rt.log.error("policy failed", trial=tid, step=obs.step, exc_info=True)
                return self._fail(tid, obs.step, f"{type(exc).__name__}: {exc}")
            latency = time.perf_counter() - t0
            self.bus.publish(self.bus.keys.trial(tid, "cmd"), cmd)
            hidden = b.policy.hidden_state()
            self.bus.publish(
                self.bus.keys.trial(tid, "policy"),
                PolicyStep(
                    tid,
                    obs.step,
                    hidden if hidden is not None else PolicyStep(tid, 0).hidden,
                    latency,
                    b.policy.model_id,
                ),
            )
            busy = True
        if (sample := b.result_sub.try_recv()) is not None and self.bus.decode(sample, Result) is not None:
            self._unbind(tid)
            busy = True
        return busy

    def serve(self) -> None:
        while not self.rt.stopping.is_set():
            self._serve_queries()
            busy = False
            for tid, binding in list(self.trials.items()):
                busy |= self._serve_trial(tid, binding)
            if not busy:
                time.sleep(0.0005)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="knotlab-policy",
        description=DESCRIPTION,
        epilog="Configured by KNOTLAB_* environment variables; see docs/config.md.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--capacity", type=int, default=4, help="trials this replica serves at once (default 4)"
    )
    args = parser.parse_args(argv)
    if args.capacity < 1:
        parser.error("--capacity must be at least 1")
    settings = settings_or_exit()
    with ServiceRuntime("policy", settings, capacity=args.capacity, announce=False) as runtime:
        PolicyReplica(runtime, args.capacity).serve()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
