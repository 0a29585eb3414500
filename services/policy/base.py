"""The one interface every knotlab policy implements, and the registry that builds them by name.

A policy knows the world only through Observations (and, for the expert alone, the privileged
State the sim publishes): ``knotlab.policy`` never imports ``knotlab.sim``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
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


@dataclass(frozen=True)
class Perturbation:
    """How the expert's demonstrations are disturbed on purpose (issue 12; ``ExpertPolicy``):
    ``miss_m``, action 2's first approach aimed this far beside the strand (a missed grasp and its
    recovery); ``noise_rad``, Gaussian noise of this std on every arm joint target."""

    miss_m: float = 0.0
    noise_rad: float = 0.0

    def __bool__(self) -> bool:
        return bool(self.miss_m or self.noise_rad)


def make_policy(name: str, model_dir: Path | None = None, perturb: Perturbation | None = None) -> Policy:
    """Build a policy by name (see :data:`knotlab.messages.POLICIES`); ``model_dir`` selects a
    checkpoint; ``perturb`` (the expert only) disturbs its demonstrations."""
    if perturb and name != "expert":
        raise PolicyError(
            f"perturbed demonstrations (miss_m {perturb.miss_m}, noise_rad {perturb.noise_rad}): "
            f"only the expert's can be, not those of {name!r}"
        )
    if name == "expert":
        from .expert import ExpertPolicy

        p = perturb or Perturbation()
        try:
            return ExpertPolicy(miss_m=p.miss_m, noise_rad=p.noise_rad)
        except ValueError as exc:
            raise PolicyError(str(exc)) from None
    if name == "handcrafted":
        from .handcrafted import HandcraftedPolicy

        return HandcraftedPolicy()
    if name == "cae-lstm":
        from .cae_lstm import CaeLstmPolicy

        return CaeLstmPolicy(model_dir)
    raise PolicyError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}")
