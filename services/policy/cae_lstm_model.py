"""The paper's model (Table I): a convolutional autoencoder (CAE) for the camera and an LSTM over
[30 image features, 14 joints, 1 proximity], in PyTorch.

CAE: 128x128x3 -> conv 32-64-128 (kernel 6, stride 2, padding 1) -> fc 1000 -> fc 30 (the image
features) -> fc 1000 -> deconv 128-64-32 -> 3 channels; batch norm and ReLU on every layer but the
output, which is a sigmoid over pixels in [0, 1] (the paper's text puts ReLU everywhere; a ReLU
output can only push a dark pixel's error to zero from above, and would let a reconstruction
leave the pixel range). The spatial sizes are 128 -> 63 -> 30 -> 14 and back 14 -> 30 -> 63 -> 128
(the middle deconvolution takes one row of output padding so the decoder mirrors the encoder).

LSTM: 45 inputs, 250 hidden and cell units, one layer; output tanh(FC(y)) = the next step's 45
values, everything scaled to [-1, 1] (:class:`Scaler`).

Configs: ``paper`` is Table I exactly; ``small`` is the CPU-friendly default (narrower layers,
same 30 features and the same 45-value interface), so a checkpoint of either drives the same policy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from knotlab.messages import JOINT_DIM

IMAGE_SIZE = 128


@dataclass(frozen=True)
class ModelConfig:
    """The CAE-LSTM's shape. ``features + JOINT_DIM + 1`` is the LSTM's input and output width."""

    name: str
    channels: tuple[int, int, int] = (32, 64, 128)
    kernel: int = 6
    fc_hidden: int = 1000
    features: int = 30
    lstm_hidden: int = 250

    @property
    def lstm_io(self) -> int:
        return self.features + JOINT_DIM + 1

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        return cls(**{**data, "channels": tuple(data["channels"])})


CONFIGS = {
    "paper": ModelConfig("paper"),
    "small": ModelConfig("small", channels=(8, 16, 16), fc_hidden=128, lstm_hidden=100),
}


def _encoder_sizes(kernel: int) -> list[int]:
    sizes = [IMAGE_SIZE]
    for _ in range(3):
        sizes.append((sizes[-1] + 2 - kernel) // 2 + 1)
    return sizes


class CAE(nn.Module):
    """Image (N, 3, 128, 128) in [0, 1] -> features (N, 30) -> reconstruction (N, 3, 128, 128)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c1, c2, c3 = cfg.channels
        k = cfg.kernel
        sizes = _encoder_sizes(k)  # 128, 63, 30, 14 for kernel 6
        self.side = sizes[-1]
        flat = c3 * self.side * self.side

        def conv(i: int, o: int) -> nn.Sequential:
            return nn.Sequential(nn.Conv2d(i, o, k, 2, 1), nn.BatchNorm2d(o), nn.ReLU())

        def linear(i: int, o: int) -> nn.Sequential:
            return nn.Sequential(nn.Linear(i, o), nn.BatchNorm1d(o), nn.ReLU())

        self.encoder = nn.Sequential(
            conv(3, c1), conv(c1, c2), conv(c2, c3), nn.Flatten(), linear(flat, cfg.fc_hidden),
            linear(cfg.fc_hidden, cfg.features),
        )  # fmt: skip
        self.expand = nn.Sequential(linear(cfg.features, cfg.fc_hidden), linear(cfg.fc_hidden, flat))
        # transposed conv: out = 2 * (in - 1) - 2 + k + output_padding; pad where the encoder floored
        pads = [
            s_big - (2 * (s_small - 1) - 2 + k) for s_big, s_small in zip(sizes[:-1], sizes[1:], strict=True)
        ]
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(c3, c2, k, 2, 1, output_padding=pads[2]), nn.BatchNorm2d(c2), nn.ReLU(),
            nn.ConvTranspose2d(c2, c1, k, 2, 1, output_padding=pads[1]), nn.BatchNorm2d(c1), nn.ReLU(),
            nn.ConvTranspose2d(c1, 3, k, 2, 1, output_padding=pads[0]), nn.Sigmoid(),
        )  # fmt: skip
        self._c3 = c3

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return self.encoder(images)

    def decode(self, features: torch.Tensor) -> torch.Tensor:
        x = self.expand(features).view(-1, self._c3, self.side, self.side)
        return self.decoder(x)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.encode(images)
        return features, self.decode(features)


class StepLSTM(nn.Module):
    """(N, T, 45) scaled inputs -> (N, T, 45) predictions of the next step, tanh(FC(LSTM))."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.lstm = nn.LSTM(cfg.lstm_io, cfg.lstm_hidden, num_layers=1, batch_first=True)
        self.head = nn.Linear(cfg.lstm_hidden, cfg.lstm_io)

    def forward(
        self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        y, state = self.lstm(x, state)
        return torch.tanh(self.head(y)), state


@dataclass(frozen=True)
class Scaler:
    """Per-value linear map of [low, high] onto [-1, 1] (the paper scales every input so); a value
    that never changed in the data maps to 0."""

    low: np.ndarray
    high: np.ndarray

    @classmethod
    def fit(cls, data: np.ndarray, margin: float = 0.05) -> Scaler:
        """Bounds from (n, d) data, widened by ``margin`` of the range each side, so that a slightly
        larger value online still lands inside tanh's range."""
        low, high = data.min(axis=0).astype(np.float64), data.max(axis=0).astype(np.float64)
        pad = (high - low) * margin
        return cls(low - pad, high + pad)

    def scale(self, x: np.ndarray) -> np.ndarray:
        span = self.high - self.low
        safe = np.where(span > 0, span, 1.0)
        return np.where(span > 0, 2.0 * (x - self.low) / safe - 1.0, 0.0).astype(np.float32)

    def unscale(self, y: np.ndarray) -> np.ndarray:
        span = self.high - self.low
        return (
            self.low + (np.asarray(y, dtype=np.float64) + 1.0) * 0.5 * np.where(span > 0, span, 0.0)
        ).astype(np.float64)

    def as_dict(self) -> dict:
        return {"low": self.low.tolist(), "high": self.high.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> Scaler:
        return cls(np.asarray(data["low"], dtype=np.float64), np.asarray(data["high"], dtype=np.float64))


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """(N, 128, 128, 3) uint8 -> (N, 3, 128, 128) float in [0, 1]."""
    # np.require copies only an array torch cannot share (read-only decoded frames, strided views);
    # .contiguous(): always plain NCHW memory, so the convolutions take one code path whatever the
    # frame's strides (a batch axis of one has stride 0 from ``image[None]`` and 49152 from a copy,
    # and torch then keeps the permuted tensor channels-last or not; the two round differently in
    # float32: the replica's and the in-process commands were 2.5e-7 rad apart on one frame)
    tensor = torch.from_numpy(np.require(images, np.uint8, ["C", "W"])).permute(0, 3, 1, 2)
    return tensor.float().contiguous().div_(255.0)
