"""One trial's control loop, shared by the sim service and the in-process runner.

Both call :func:`run_episode` with a world and a ``command_for`` function: the service's waits for
the policy's Command on the bus, the in-process runner's calls ``policy.act`` directly. Keeping one
loop is what makes the two give identical trajectories for the same seed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from knotlab.messages import Command, Event, Observation, Result, State, TrialSpec

DEFAULT_MAX_DURATION_S = 90.0


class CommandTimeout(Exception):
    """No command answered an observation in time (lockstep)."""


class WorldLike(Protocol):
    def reset(self, spec: TrialSpec) -> Observation: ...
    def step(self, command: Command) -> Observation: ...
    def privileged_state(self) -> State: ...
    def judge(self) -> Result: ...
    def drain_events(self) -> list[Event]: ...


@dataclass
class EpisodeSinks:
    """Where a running episode's messages go (the service publishes them; a recorder writes them)."""

    observation: Callable[[Observation], None] = lambda m: None
    state: Callable[[State], None] = lambda m: None
    event: Callable[[Event], None] = lambda m: None
    command: Callable[[Command], None] = lambda m: None


def _publish_events(world: WorldLike, sinks: EpisodeSinks) -> None:
    for ev in world.drain_events():
        sinks.event(ev)


def run_episode(
    world: WorldLike,
    spec: TrialSpec,
    command_for: Callable[[Observation], Command],
    sinks: EpisodeSinks | None = None,
    first_obs: Observation | None = None,
    should_stop: Callable[[], bool] = lambda: False,
) -> Result:
    """Run ``spec`` to its judged result.

    ``command_for(obs)`` returns the Command answering ``obs`` (it may raise :class:`CommandTimeout`).
    The trial ends when a command says ``done``, at ``spec.max_steps`` control steps, or at
    ``spec.max_duration_s`` of sim time; it is then judged as usual. A timeout, a command
    carrying an ``error`` (the policy could not answer) or ``should_stop`` ends it without a
    judge, as an error.
    """
    sinks = sinks or EpisodeSinks()
    wall0 = time.perf_counter()
    obs = first_obs if first_obs is not None else world.reset(spec)
    max_duration_s = spec.max_duration_s or DEFAULT_MAX_DURATION_S
    steps = 0
    error = ""
    while True:
        sinks.observation(obs)
        sinks.state(world.privileged_state())
        _publish_events(world, sinks)
        if spec.max_steps is not None and steps >= spec.max_steps:
            break
        if obs.sim_time_s >= max_duration_s:
            break
        if should_stop():
            error = "stopped"
            break
        try:
            cmd = command_for(obs)
        except CommandTimeout:
            error = "command_timeout"
            break
        sinks.command(cmd)
        if cmd.error:
            error = f"policy_error: {cmd.error}"
            break
        if cmd.done:
            break
        obs = world.step(cmd)
        steps += 1
    if error:
        _publish_events(world, sinks)
        return Result(
            trial_id=spec.trial_id,
            success=False,
            reason=error,
            error=error,
            steps=steps,
            sim_time_s=obs.sim_time_s,
            wall_s=time.perf_counter() - wall0,
        )
    result = world.judge()
    _publish_events(world, sinks)
    result.steps = steps
    result.wall_s = time.perf_counter() - wall0
    return result
