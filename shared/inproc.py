"""The in-process runner: World + Policy (+ EpisodeWriter) composed without the bus.

It drives the same episode loop as the sim service (``knotlab.sim.episode.run_episode``), so the
same spec and seed give the same trajectory in-process and over zenoh. This module and the CLI
root are the only places that compose the rooms.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from knotlab.messages import Command, Event, Observation, PolicyStep, Result, TrialSpec
from knotlab.policy.base import PolicyError


@dataclass
class TrialRecord:
    """One trial's outcome, as ``knotlab eval`` writes it (one JSON object per trial)."""

    spec: dict[str, Any]
    seed: int
    success: bool
    judge: dict[str, Any]
    steps: int
    wall_s: float
    error: str = ""
    #: the sim's phase and grasp events (step, kind, name, detail): where the failure causes are
    #: counted from (a grasp missed in action 2, a grasp lost)
    events: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def from_result(cls, spec: TrialSpec, result: Result, events: list[Event] | None = None) -> TrialRecord:
        from dataclasses import asdict

        judge = {
            "knot_found": result.knot_found,
            "reason": result.reason,
            "invariants": result.invariants,
            "tug": result.tug,
            "sim_time_s": result.sim_time_s,
        }
        return cls(
            asdict(spec),
            spec.seed,
            bool(result.success),
            judge,
            result.steps,
            round(result.wall_s, 3),
            result.error,
            [
                {"step": e.step, "kind": e.kind, "name": e.name, "detail": dict(e.detail)}
                for e in events or []
                if e.kind in ("phase", "grasp")
            ],
        )


def run_trial(
    world: Any,
    policy: Any,
    spec: TrialSpec,
    writer: Any | None = None,
    events: list[Event] | None = None,
) -> Result:
    """Run one trial of ``policy`` in ``world``; with ``writer`` (an EpisodeWriter) record it all;
    with ``events``, append the sim's events to that list."""
    from knotlab.sim.episode import EpisodeSinks, run_episode

    spec = spec.validated()
    policy.reset(spec)
    sinks = EpisodeSinks()

    def on_event(event: Event) -> None:
        if events is not None:
            events.append(event)
        if writer is not None:
            writer.write(event)

    if writer is not None:
        writer.write_spec(spec)
        sinks = EpisodeSinks(
            observation=writer.write, state=writer.write, event=on_event, command=writer.write
        )
    elif events is not None:
        sinks = EpisodeSinks(event=on_event)

    def command_for(obs: Observation) -> Command:
        if policy.privileged:
            policy.observe_state(world.privileged_state())
        t0 = time.perf_counter()
        try:
            cmd = policy.act(obs)
        except PolicyError as exc:  # an observation it cannot read: the trial ends with the reason
            return Command(spec.trial_id, obs.step, obs.joints, error=f"{type(exc).__name__}: {exc}")
        latency = time.perf_counter() - t0
        hidden = policy.hidden_state()
        if writer is not None and hidden is not None:
            writer.write(PolicyStep(spec.trial_id, obs.step, hidden, latency, policy.model_id))
        return cmd

    result = run_episode(world, spec, command_for, sinks)
    if writer is not None:
        writer.write(result)
    return result
