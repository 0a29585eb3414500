"""The one interface every knotlab policy implements, and the registry that builds them by name.

A policy knows the world only through Observations (and, for the expert alone, the privileged
State the sim publishes): ``knotlab.policy`` never imports ``knotlab.sim``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np

from knotlab.messages import POLICIES, Command, Observation, State, TrialSpec


class PolicyError(ValueError):
    """A policy cannot be built or cannot serve a spec; the message says why."""


class Policy(ABC):
    """``reset(spec)`` before a trial, then ``act(obs) -> Command`` once per control step."""

    name: str = ""
    #: whether the policy reads the privileged state (only the expert may)
    privileged: bool = False

    @property
    def model_id(self) -> str:
        """What produced the commands (a checkpoint id for learned policies)."""
        return self.name

    @abstractmethod
    def reset(self, spec: TrialSpec) -> None:
        """Forget the last trial and get ready for ``spec``."""

    @abstractmethod
    def act(self, obs: Observation) -> Command:
        """The Command answering ``obs`` (its ``step``), with the next 14 joint targets."""

    def observe_state(self, state: State) -> None:  # noqa: B027 - a no-op unless privileged
        """Receive the privileged state of the observation about to be acted on (expert only)."""

    def hidden_state(self) -> np.ndarray | None:
        """The recurrent state after the last ``act`` (learned policies), for analysis."""
        return None


def make_policy(name: str, model_dir: Path | None = None) -> Policy:
    """Build a policy by name (see :data:`knotlab.messages.POLICIES`); ``model_dir`` selects a checkpoint."""
    if name == "expert":
        from .expert import ExpertPolicy

        return ExpertPolicy()
    if name == "handcrafted":
        from .handcrafted import HandcraftedPolicy

        return HandcraftedPolicy()
    if name == "cae-lstm":
        from .cae_lstm import CaeLstmPolicy

        return CaeLstmPolicy(model_dir)
    raise PolicyError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}")
