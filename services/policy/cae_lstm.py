"""The learned policy: the paper's CAE-LSTM acting online from camera, joints and proximity alone.

Per step (the paper's online loop): the camera image -> the CAE's 30 features; [features, 14
joints, proximity] scaled to [-1, 1] -> one LSTM step (hidden state carried over; h0 = 0 at every
reset) -> the predicted next step, whose 14 joints, scaled back, are the robot's next targets
(clipped to the joint limits; the world's safety layer limits the jump per step).

A checkpoint is a folder written by :mod:`.cae_lstm_train` (``model.safetensors`` +
``config.json``); anything missing or inconsistent in it is a :class:`PolicyError` naming the file.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch

from knotlab import robot as rb
from knotlab.config import CHECKPOINT_FILES, Settings
from knotlab.messages import JOINT_DIM, Command, Observation, TrialSpec

from .base import Policy, PolicyError
from .cae_lstm_model import CAE, IMAGE_SIZE, ModelConfig, Scaler, StepLSTM, images_to_tensor
from .cae_lstm_train import CHECKPOINT_FORMAT

DEFAULT_MODEL_DIR = Settings.model_fields["model_dir"].default  # KNOTLAB_MODEL_DIR's default
#: the camera frame the CAE reads (height, width, RGB)
CAE_INPUT_SHAPE = (IMAGE_SIZE, IMAGE_SIZE, 3)
#: a learned trial lasts the longest demonstration's steps times this, then the policy says done
HORIZON_MARGIN = 1.1


class CheckpointError(PolicyError):
    """A checkpoint folder cannot be loaded; the message names the file and what is wrong."""


def load_checkpoint(folder: Path) -> tuple[dict, CAE, StepLSTM, Scaler]:
    """(config.json content, CAE, LSTM, scaler) of a checkpoint folder, the nets in eval mode."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    folder = Path(folder)
    meta_path, weights_path = (folder / name for name in CHECKPOINT_FILES)
    for path in (meta_path, weights_path):
        if not path.is_file():
            raise CheckpointError(
                f"cae-lstm checkpoint: {path} is missing (make model, or knotlab train --out {folder})"
            )
    try:
        meta = json.loads(meta_path.read_text())
    except ValueError as exc:
        raise CheckpointError(f"cae-lstm checkpoint: {meta_path} is not JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise CheckpointError(
            f"cae-lstm checkpoint: {meta_path} has format {found!r}, expected {CHECKPOINT_FORMAT!r}"
        )
    try:
        cfg = ModelConfig.from_dict(meta["model"])
        scaler = Scaler.from_dict(meta["scaler"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(
            f"cae-lstm checkpoint: {meta_path}: bad model or scaler entry ({exc!r})"
        ) from None
    names = (meta.get("layout") or {}).get("joint_names")
    if names != list(rb.JOINT_NAMES):
        if not isinstance(names, list):
            raise CheckpointError(
                f"cae-lstm checkpoint: {meta_path} names no joint order (layout.joint_names); "
                "retrain it with knotlab train"
            )
        pairs = enumerate(zip(names, rb.JOINT_NAMES, strict=False))  # a shorter list: counted below
        diff = next(
            (f"joint {i} is {a!r} there, {b!r} here" for i, (a, b) in pairs if a != b),
            f"{len(names)} joints there, {len(rb.JOINT_NAMES)} here",
        )
        raise CheckpointError(
            f"cae-lstm checkpoint: {meta_path}: its joint order is not the world's ({diff})"
        )
    if scaler.low.shape != (cfg.lstm_io,) or scaler.high.shape != (cfg.lstm_io,):
        raise CheckpointError(f"cae-lstm checkpoint: {meta_path}: scaler bounds are not {cfg.lstm_io} values")
    try:
        weights = load_file(str(weights_path))
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(
            f"cae-lstm checkpoint: {weights_path} is not a safetensors file ({exc})"
        ) from None
    cae, lstm = CAE(cfg), StepLSTM(cfg)
    try:
        cae.load_state_dict({k[4:]: v for k, v in weights.items() if k.startswith("cae.")})
        lstm.load_state_dict({k[5:]: v for k, v in weights.items() if k.startswith("lstm.")})
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise CheckpointError(
            f"cae-lstm checkpoint: {weights_path} does not fit its config.json: {first}"
        ) from None
    cae.eval()
    lstm.eval()
    return meta, cae, lstm, scaler


MAX_LOADED_CHECKPOINTS = 4
"""Checkpoint folders a process keeps loaded at once (a replica serving runs of several models)."""
_LOADED: OrderedDict[str, tuple[tuple[int, int], tuple[dict, CAE, StepLSTM, Scaler]]] = OrderedDict()


def _shared_checkpoint(folder: Path) -> tuple[dict, CAE, StepLSTM, Scaler]:
    """One loaded copy per checkpoint folder (the newest file versions; the least recently used of
    more than :data:`MAX_LOADED_CHECKPOINTS` folders is let go): a replica binds many trials, and
    the nets are only read (eval mode, no grad); each policy keeps its own recurrent state."""
    try:
        key = str(folder.resolve())
        version = (
            (folder / CHECKPOINT_FILES[0]).stat().st_mtime_ns,
            (folder / CHECKPOINT_FILES[1]).stat().st_mtime_ns,
        )
    except OSError:
        return load_checkpoint(folder)  # names what is missing
    held = _LOADED.get(key)
    if held is None or held[0] != version:
        _LOADED[key] = (version, load_checkpoint(folder))  # a failed load caches nothing
    _LOADED.move_to_end(key)
    while len(_LOADED) > MAX_LOADED_CHECKPOINTS:
        _LOADED.popitem(last=False)
    return _LOADED[key][1]


def loaded_checkpoints() -> list[str]:
    """The checkpoint folders this process holds loaded, least recently used first."""
    return list(_LOADED)


class CaeLstmPolicy(Policy):
    """The paper's model, one trial at a time (a replica builds one per bound trial)."""

    name = "cae-lstm"

    def __init__(self, model_dir: Path | None = None):
        self.model_dir = Path(model_dir) if model_dir is not None else DEFAULT_MODEL_DIR
        self.meta, self.cae, self.lstm, self.scaler = _shared_checkpoint(self.model_dir)
        self.features = int(self.meta["model"]["features"])
        # the paper's robot plays a motion as long as its demonstrations and stops: here the
        # longest demonstration's steps and a tenth more (a checkpoint without it acts until the
        # trial's time limit)
        longest = int(self.meta.get("data", {}).get("longest_steps", 0))
        self.horizon = math.ceil(longest * HORIZON_MARGIN) if longest > 0 else None
        self._state: tuple[torch.Tensor, torch.Tensor] | None = None
        self._t = 0
        torch.set_num_threads(1)  # one trial per core: replicas scale out, not up

    @property
    def model_id(self) -> str:
        return str(self.meta["model_id"])

    def reset(self, spec: TrialSpec) -> None:
        self._state = None  # h0 = c0 = 0, as in the paper
        self._t = 0

    @torch.no_grad()
    def act(self, obs: Observation) -> Command:
        if self.horizon is not None and self._t >= self.horizon:
            return Command(obs.trial_id, obs.step, obs.joints.copy(), done=True)
        self._t += 1
        if obs.image.shape != CAE_INPUT_SHAPE or obs.image.dtype != np.uint8:
            raise PolicyError(
                f"observation of step {obs.step}: image {obs.image.dtype} {tuple(obs.image.shape)}, "
                f"the CAE reads uint8 {CAE_INPUT_SHAPE}"
            )
        if obs.joints.shape != (JOINT_DIM,):
            raise PolicyError(
                f"observation of step {obs.step}: {obs.joints.shape} joints, not ({JOINT_DIM},)"
            )
        features = self.cae.encode(images_to_tensor(obs.image[None]))[0].numpy().astype(np.float64)
        x = np.concatenate([features, obs.joints, [obs.proximity]])
        scaled = torch.from_numpy(self.scaler.scale(x))[None, None]
        pred, self._state = self.lstm(scaled, self._state)
        nxt = self.scaler.unscale(pred[0, 0].numpy())
        targets = np.clip(nxt[self.features : self.features + JOINT_DIM], rb.JOINT_LOWER, rb.JOINT_UPPER)
        return Command(obs.trial_id, obs.step, targets, phase="")

    def hidden_state(self) -> np.ndarray | None:
        return None if self._state is None else self._state[0][0, 0].numpy().copy()
