"""Training the CAE-LSTM on recorded episodes, as the paper did: the CAE first on the images, then
the LSTM on the sequences of [image features, joints, proximity] scaled to [-1, 1].

    knotlab train --data data/demos/exp1 --config small --out models/default

Reads a dataset folder (``knotlab.recorder.dataset``: MCAP episodes + manifest). By default only
successful episodes are used, as the paper kept only successful runs; ``keep="all"`` trains on
every complete episode (plumbing checks). Losses (the paper's): the CAE's pixel MSE; the LSTM's
squared error of the next step's features, joints and proximity. Augmentation (the paper's kinds):
Gaussian pixel noise and a random brightness and colour gain per image for the CAE, Gaussian noise
on the LSTM's inputs. Adam, lr 0.001, betas (0.9, 0.999); the CAE's batch is 24 images.

The checkpoint is a folder: ``model.safetensors`` (CAE and LSTM weights) and ``config.json`` (the
model config, the scaling bounds, the model id, which dataset bytes it learned from, the training
settings and loss history), plus ``training.png`` (the loss curves).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file
from torch import nn

from knotlab import robot as rb
from knotlab.messages import JOINT_DIM

from .cae_lstm_model import CAE, CONFIGS, ModelConfig, Scaler, StepLSTM, images_to_tensor

CHECKPOINT_FORMAT = "knotlab.cae-lstm/1"


class TrainingError(ValueError):
    """The data or the settings cannot train a model; the message says what is wrong."""


@dataclass(frozen=True)
class TrainSettings:
    config: str = "small"
    cae_epochs: int = 300  # the paper's
    lstm_epochs: int = 20000  # the paper's
    batch: int = 24  # the paper's CAE batch
    lr: float = 1e-3
    pixel_noise: float = 0.02  # std of Gaussian pixel noise (pixels in [0, 1])
    colour_gain: float = 0.1  # per image: brightness and per-channel gains in 1 +- this
    input_noise: float = 0.02  # std of Gaussian noise on the LSTM's scaled inputs
    keep: str = "success"  # "success" (the paper) or "all"
    seed: int = 0
    # a checkpoint folder whose trained CAE is taken as it is (only the LSTM is trained): the CAE is
    # ~85% of a small model's training time on 2 cores, and an LSTM variant on the same scenes
    # needs no new one; its config must be ``config``
    cae_from: str | None = None
    # the weight of the joints' and the proximity's squared errors beside the image features' in
    # the LSTM's loss (the paper: 1, every value alike); the features are 30 of the 45 values
    joint_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.config not in CONFIGS:
            raise TrainingError(f"config: expected one of {sorted(CONFIGS)}, got {self.config!r}")
        if self.keep not in ("success", "all"):
            raise TrainingError(f"keep: expected success or all, got {self.keep!r}")
        if not self.joint_weight > 0.0:
            raise TrainingError(f"joint_weight: must be > 0, got {self.joint_weight}")
        for name in ("cae_epochs", "lstm_epochs", "batch"):
            if getattr(self, name) < 1:
                raise TrainingError(f"{name}: must be >= 1, got {getattr(self, name)}")


@dataclass
class Episodes:
    """Aligned steps of the episodes used: per episode (T, 128, 128, 3) images, (T, 14) joints,
    (T, 1) proximity."""

    images: list[np.ndarray] = field(default_factory=list)
    joints: list[np.ndarray] = field(default_factory=list)
    proximity: list[np.ndarray] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    digest: str = ""

    @property
    def steps(self) -> int:
        return sum(len(j) for j in self.joints)


def load_episodes(folder: Path, keep: str = "success") -> Episodes:
    """The complete episodes of a dataset folder (successful ones only unless ``keep='all'``)."""
    from knotlab.recorder.dataset import Dataset
    from knotlab.recorder.episode import EpisodeReader

    folder = Path(folder)
    if not folder.is_dir():
        raise TrainingError(f"data: {folder} is not a folder of recorded episodes")
    dataset = Dataset.scan(folder, save=False)
    entries = [e for e in dataset if e.status == "complete" and (keep == "all" or e.success)]
    if not entries:
        what = (
            "complete episodes"
            if keep == "all"
            else "successful complete episodes (keep='all' takes failures too)"
        )
        raise TrainingError(f"data: {folder} has no {what}; it holds {len(dataset)} episode(s)")
    out = Episodes()
    h = hashlib.sha256()
    for entry in sorted(entries, key=lambda e: e.file):
        with EpisodeReader(dataset.path(entry)) as reader:
            steps = list(reader.steps())
        if len(steps) < 2:
            continue
        out.images.append(np.stack([s.image for s in steps]))
        out.joints.append(np.stack([s.joints for s in steps]).astype(np.float64))
        out.proximity.append(np.array([[s.proximity] for s in steps], dtype=np.float64))
        out.files.append(entry.file)
        h.update(entry.sha256.encode())
    if not out.files:
        raise TrainingError(f"data: no episode in {folder} has two or more steps")
    out.digest = h.hexdigest()
    return out


def _augment(images: torch.Tensor, s: TrainSettings, gen: torch.Generator) -> torch.Tensor:
    n = images.shape[0]
    gain = 1.0 + s.colour_gain * (2 * torch.rand(n, 3, 1, 1, generator=gen) - 1)
    bright = 1.0 + s.colour_gain * (2 * torch.rand(n, 1, 1, 1, generator=gen) - 1)
    noisy = images * gain * bright + s.pixel_noise * torch.randn(images.shape, generator=gen)
    return noisy.clamp_(0.0, 1.0)


def train_cae(
    cae: CAE, images: np.ndarray, s: TrainSettings, progress: Callable[[int, float], None]
) -> list[float]:
    """Fit the CAE to (N, 128, 128, 3) uint8 images; returns the mean loss of every epoch."""
    gen = torch.Generator().manual_seed(s.seed)
    opt = torch.optim.Adam(cae.parameters(), lr=s.lr, betas=(0.9, 0.999))
    data = images_to_tensor(images)
    n = len(data)
    batch = min(s.batch, n) if n > 1 else 1
    history = []
    cae.train()
    for epoch in range(s.cae_epochs):
        order = torch.randperm(n, generator=gen)
        total, count = 0.0, 0
        # batch norm needs two or more images in a batch: a last batch of one joins the one before
        starts = list(range(0, n, batch))
        if len(starts) > 1 and n - starts[-1] < 2:
            starts.pop()
        for i, start in enumerate(starts):
            stop = starts[i + 1] if i + 1 < len(starts) else n
            clean = data[order[start:stop]]
            _, recon = cae(_augment(clean, s, gen))
            loss = nn.functional.mse_loss(recon, clean)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(clean)
            count += len(clean)
        history.append(total / count)
        progress(epoch, history[-1])
    cae.eval()
    return history


@torch.no_grad()
def encode(cae: CAE, images: np.ndarray, chunk: int = 64) -> np.ndarray:
    """Image features (N, features) of (N, 128, 128, 3) uint8 images, the CAE in eval mode."""
    cae.eval()
    return np.concatenate(
        [cae.encode(images_to_tensor(images[i : i + chunk])).numpy() for i in range(0, len(images), chunk)]
    ).astype(np.float64)


def train_lstm(
    lstm: StepLSTM,
    sequences: list[np.ndarray],
    s: TrainSettings,
    progress: Callable[[int, float], None],
    features: int | None = None,
) -> list[float]:
    """Fit the LSTM to predict step t+1 from steps 0..t of every scaled (T, 45) sequence (all
    sequences in one padded batch, padding masked out); returns the loss of every epoch. The
    values from column ``features`` on (joints, proximity) weigh ``s.joint_weight`` in the loss."""
    gen = torch.Generator().manual_seed(s.seed + 1)
    opt = torch.optim.Adam(lstm.parameters(), lr=s.lr, betas=(0.9, 0.999))
    longest = max(len(q) for q in sequences) - 1
    width = sequences[0].shape[1]
    x = torch.zeros(len(sequences), longest, width)
    y = torch.zeros(len(sequences), longest, width)
    mask = torch.zeros(len(sequences), longest, 1)
    for i, q in enumerate(sequences):
        t = torch.from_numpy(q.astype(np.float32))
        x[i, : len(q) - 1], y[i, : len(q) - 1], mask[i, : len(q) - 1] = t[:-1], t[1:], 1.0
    weight = torch.ones(width)
    if features is not None:
        weight[features:] = s.joint_weight
    denom = mask.sum() * weight.sum()
    history = []
    lstm.train()
    for epoch in range(s.lstm_epochs):
        noisy = x + s.input_noise * torch.randn(x.shape, generator=gen)
        pred, _ = lstm(noisy)
        loss = (((pred - y) ** 2) * weight * mask).sum() / denom
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
        progress(epoch, history[-1])
    lstm.eval()
    return history


def _reused_cae(folder: Path, cfg: ModelConfig) -> tuple[CAE, list[float], str]:
    """(the CAE of checkpoint ``folder``, its training losses, its model id); refused unless it was
    built with the model config ``cfg``."""
    from .cae_lstm import CheckpointError, load_checkpoint

    try:
        meta, cae, _, _ = load_checkpoint(folder)
    except CheckpointError as exc:
        raise TrainingError(f"cae_from: {exc}") from None
    if ModelConfig.from_dict(meta["model"]) != cfg:
        raise TrainingError(
            f"cae_from: {folder} was trained with the {meta['model'].get('name')!r} config "
            f"{meta['model']}, not {cfg.name!r} {cfg.as_dict()}"
        )
    cae.train(False)
    losses = list(meta.get("training", {}).get("cae_loss") or [float("nan")])
    return cae, losses, str(meta["model_id"])


def save_checkpoint(
    out: Path, cfg: ModelConfig, cae: CAE, lstm: StepLSTM, scaler: Scaler, **extra: Any
) -> dict:
    """Write ``model.safetensors`` and ``config.json`` into ``out``; the model id is a hash of the
    weights. ``extra`` (data, training) goes into config.json beside what loading needs; returns it."""
    state = {f"cae.{k}": v for k, v in cae.state_dict().items()}
    state.update({f"lstm.{k}": v for k, v in lstm.state_dict().items()})
    weights = {k: v.detach().contiguous().clone() for k, v in state.items()}
    h = hashlib.sha256()
    for k in sorted(weights):
        h.update(k.encode())
        h.update(weights[k].numpy().tobytes())
    model_id = f"cae-lstm-{cfg.name}-{h.hexdigest()[:12]}"
    out.mkdir(parents=True, exist_ok=True)
    save_file(
        weights, str(out / "model.safetensors"), metadata={"format": CHECKPOINT_FORMAT, "model_id": model_id}
    )
    meta = {
        "format": CHECKPOINT_FORMAT,
        "model_id": model_id,
        "model": cfg.as_dict(),
        # the joints' order as the model learned them: a world that orders them otherwise is refused
        "layout": {
            "features": cfg.features,
            "joints": JOINT_DIM,
            "joint_names": list(rb.JOINT_NAMES),
            "proximity": 1,
        },
        "scaler": scaler.as_dict(),
        **extra,
    }
    (out / "config.json").write_text(json.dumps(meta, indent=1))
    return meta


def train(
    data: Path,
    out: Path,
    settings: TrainSettings,
    progress: Callable[[str, int, int, float], None] = lambda stage, i, n, loss: None,
) -> dict[str, Any]:
    """Train on the dataset folder ``data`` and write the checkpoint folder ``out``; returns its
    config.json content. ``progress(stage, epoch, epochs, loss)`` follows both stages."""
    torch.manual_seed(settings.seed)
    cfg: ModelConfig = CONFIGS[settings.config]
    episodes = load_episodes(data, settings.keep)
    t0 = time.perf_counter()
    if settings.cae_from is not None:
        cae, cae_loss, cae_origin = _reused_cae(Path(settings.cae_from), cfg)
        progress("cae", settings.cae_epochs - 1, settings.cae_epochs, cae_loss[-1])
    else:
        cae, cae_origin = CAE(cfg), None
        all_images = np.concatenate(episodes.images)
        cae_loss = train_cae(
            cae, all_images, settings, lambda i, loss: progress("cae", i, settings.cae_epochs, loss)
        )
    cae_s = time.perf_counter() - t0
    features = [encode(cae, im) for im in episodes.images]
    rows = [
        np.hstack([f, j, p]) for f, j, p in zip(features, episodes.joints, episodes.proximity, strict=True)
    ]
    scaler = Scaler.fit(np.vstack(rows))
    lstm = StepLSTM(cfg)
    t1 = time.perf_counter()
    lstm_loss = train_lstm(
        lstm,
        [scaler.scale(r) for r in rows],
        settings,
        lambda i, loss: progress("lstm", i, settings.lstm_epochs, loss),
        features=cfg.features,
    )
    lstm_s = time.perf_counter() - t1

    meta = save_checkpoint(
        out,
        cfg,
        cae,
        lstm,
        scaler,
        data={
            "folder": str(data),
            "digest": episodes.digest,
            "episodes": len(episodes.files),
            "steps": episodes.steps,
            # the learned policy acts this long and no longer (cae_lstm.CaeLstmPolicy.horizon)
            "longest_steps": max(len(j) for j in episodes.joints),
            "keep": settings.keep,
            "files": episodes.files,
        },
        training={
            **asdict(settings),
            "cae_final_loss": cae_loss[-1],
            "cae_from_model_id": cae_origin,
            "lstm_final_loss": lstm_loss[-1],
            "cae_seconds": round(cae_s, 2),
            "lstm_seconds": round(lstm_s, 2),
            "torch": torch.__version__,
            "cae_loss": cae_loss,
            "lstm_loss": lstm_loss[:: max(1, len(lstm_loss) // 500)],
        },
    )
    _plot(out / "training.png", cae_loss, lstm_loss, meta["model_id"])
    return meta


def _plot(path: Path, cae_loss: list[float], lstm_loss: list[float], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for ax, loss, name in ((axes[0], cae_loss, "CAE pixel MSE"), (axes[1], lstm_loss, "LSTM next-step MSE")):
        ax.plot(np.arange(1, len(loss) + 1), loss)
        ax.set_yscale("log")
        ax.set_xlabel("epoch")
        ax.set_title(name)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
