"""The paper's analysis of the learned policy: PCA of the LSTM's hidden states.

    knotlab pca data/episodes/run-0007-*.mcap data/eval-white/ --out docs/img/pca

Reads the ``policy.step`` channel (hidden state per control step) of recorded episodes, fits one
PCA over every step of every episode, and draws what the paper shows: the trajectories in PC1-PC2
and PC1-PC3 (the paper saw bowknot and overhand trajectories start and end together and split in
action 2), and each episode's averaged hidden state (the paper saw them cluster by knot, by
pattern, and by training vs. unseen rope). Writes ``pca.png`` and ``pca.json`` (explained variance,
and per episode its condition and averaged components) into the output folder.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


class AnalysisError(ValueError):
    """The episodes cannot be analysed; the message says which file and why."""


@dataclass
class HiddenTrajectory:
    file: str
    knot: str
    pattern: int | None
    rope: str
    success: bool | None
    steps: np.ndarray  # (T,)
    hidden: np.ndarray  # (T, H)

    @property
    def condition(self) -> str:
        return f"{self.knot}{f' p{self.pattern}' if self.pattern else ''}, {self.rope}"


def episode_files(paths: list[Path]) -> list[Path]:
    """The .mcap files among ``paths`` (folders are searched, not recursively)."""
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            files.extend(sorted(path.glob("*.mcap")))
        elif path.is_file():
            files.append(path)
        else:
            raise AnalysisError(f"{path}: no such file or folder")
    return files


def load_hidden(files: list[Path]) -> list[HiddenTrajectory]:
    """The hidden-state trajectory of every episode that has one (a learned policy's)."""
    from knotlab.recorder import schemas as sc
    from knotlab.recorder.episode import CorruptEpisodeError, EpisodeReader

    out, skipped = [], []
    for path in files:
        try:
            with EpisodeReader(path) as reader:
                spec, result = reader.spec, reader.result
                steps = [(m.step, m.hidden) for _, m in reader.messages([sc.POLICY]) if len(m.hidden)]
        except (CorruptEpisodeError, OSError, ValueError) as exc:
            raise AnalysisError(f"{path}: not a readable episode ({exc})") from None
        if not steps:
            skipped.append(path.name)
            continue
        widths = {len(h) for _, h in steps}
        if len(widths) != 1:
            raise AnalysisError(f"{path}: hidden states of different widths {sorted(widths)}")
        out.append(
            HiddenTrajectory(
                file=path.name,
                knot=spec.knot if spec else "?",
                pattern=spec.pattern if spec else None,
                rope=spec.rope if spec else "?",
                success=bool(result.success) if result else None,
                steps=np.array([s for s, _ in steps]),
                hidden=np.stack([h for _, h in steps]).astype(np.float64),
            )
        )
    if not out:
        raise AnalysisError(
            f"none of the {len(files)} episode(s) has hidden states (policy.step): record a learned "
            f"policy's trials (skipped: {', '.join(skipped[:5])}{' ...' if len(skipped) > 5 else ''})"
        )
    if len({t.hidden.shape[1] for t in out}) != 1:
        raise AnalysisError(
            "the episodes come from models with different hidden sizes: analyse one model at a time"
        )
    return out


def fit_pca(
    trajectories: list[HiddenTrajectory], components: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean (H,), axes (k, H), explained variance ratio (k,)) over every step of every episode."""
    data = np.vstack([t.hidden for t in trajectories])
    mean = data.mean(axis=0)
    _, sv, vt = np.linalg.svd(data - mean, full_matrices=False)
    var = sv**2
    k = min(components, len(sv))
    ratio = var[:k] / var.sum() if var.sum() > 0 else np.zeros(k)
    return mean, vt[:k], ratio


def analyse(paths: list[Path], out: Path) -> dict[str, Any]:
    """Fit the PCA on the episodes at ``paths``, write pca.png and pca.json into ``out``; returns the JSON."""
    trajectories = load_hidden(episode_files(paths))
    mean, axes, ratio = fit_pca(trajectories)
    projected = [(t.hidden - mean) @ axes.T for t in trajectories]
    summary = {
        "episodes": len(trajectories),
        "steps": int(sum(len(t.steps) for t in trajectories)),
        "hidden_size": int(trajectories[0].hidden.shape[1]),
        "explained_variance_ratio": [round(float(r), 4) for r in ratio],
        "per_episode": [
            {
                "file": t.file,
                "condition": t.condition,
                "success": t.success,
                "mean_components": [round(float(v), 4) for v in p.mean(axis=0)],
            }
            for t, p in zip(trajectories, projected, strict=True)
        ],
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "pca.json").write_text(json.dumps(summary, indent=1))
    _plot(out / "pca.png", trajectories, projected, ratio)
    return summary


def _plot(
    path: Path, trajectories: list[HiddenTrajectory], projected: list[np.ndarray], ratio: np.ndarray
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conditions = sorted({t.condition for t in trajectories})
    colour = {c: plt.get_cmap("tab10")(i % 10) for i, c in enumerate(conditions)}
    k = projected[0].shape[1]
    pairs = [(0, 1), (0, 2)] if k >= 3 else [(0, min(1, k - 1))]
    fig, axes = plt.subplots(1, len(pairs) + 1, figsize=(4.2 * (len(pairs) + 1), 3.8))
    for ax, (a, b) in zip(axes, pairs, strict=False):
        for t, p in zip(trajectories, projected, strict=True):
            ax.plot(p[:, a], p[:, b], color=colour[t.condition], lw=0.9, alpha=0.8)
            ax.plot(p[0, a], p[0, b], "o", color=colour[t.condition], ms=4)
            ax.plot(p[-1, a], p[-1, b], "s", color=colour[t.condition], ms=4)
        ax.set_xlabel(f"PC{a + 1} ({100 * ratio[a]:.0f}%)")
        ax.set_ylabel(f"PC{b + 1} ({100 * ratio[b]:.0f}%)")
        ax.set_title("hidden-state trajectories (o start, s end)", fontsize=9)
        ax.grid(alpha=0.3)
    ax = axes[-1]
    for t, p in zip(trajectories, projected, strict=True):
        m = p.mean(axis=0)
        ax.plot(m[0], m[min(1, k - 1)], "o", color=colour[t.condition], label=t.condition)
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    ax.legend(unique.values(), unique.keys(), fontsize=7)
    ax.set_xlabel("PC1")
    ax.set_ylabel("PC2")
    ax.set_title("each episode's averaged hidden state", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
