"""Validation of the tokenizer on whole motions: joint errors, codebook usage and two pictures.

Joint errors and codebook usage are the benchmark's torchmetrics (mgpt.eval.metrics), so the
tokenizer is judged by the same code as the benchmark tables.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
import torch
from matplotlib.figure import Figure
from torch import nn

from mgpt.eval.metrics.code_usage import CodeUsage
from mgpt.eval.metrics.reconstruction import MPJPE, PAMPJPE, AccelerationError, joints_scale_to_mm
from mgpt.motion.features import features_to_joints_torch
from mgpt.motion.normalizer import Normalizer
from mgpt.render import render_filmstrip


class ReconstructionMetrics(nn.Module):
    """Denormalise features, recover joints and feed MPJPE, PA-MPJPE and ACCL (all in mm)."""

    def __init__(self, normalizer: Normalizer, skeleton: str, codebook_size: int) -> None:
        super().__init__()
        self.skeleton = skeleton
        scale = joints_scale_to_mm(skeleton)
        self.register_buffer("mean", torch.as_tensor(normalizer.mean, dtype=torch.float32), persistent=False)
        self.register_buffer(
            "scale", torch.as_tensor(np.maximum(normalizer.std, normalizer.eps), dtype=torch.float32), persistent=False
        )
        self.mpjpe = MPJPE(scale=scale)
        self.pa_mpjpe = PAMPJPE(scale=scale)
        self.accl = AccelerationError(scale=scale)
        self.codes = CodeUsage(codebook_size)
        self.last_code_counts: np.ndarray | None = None

    def joints(self, normalised: torch.Tensor) -> torch.Tensor:
        """(B, T, D) normalised features -> (B, T, J, 3) joints."""
        return features_to_joints_torch(normalised.float() * self.scale + self.mean, self.skeleton)

    def update(self, recon: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor, indices: torch.Tensor) -> None:
        """recon and target (B, T, D) normalised, same T (the model's cropped length)."""
        pred_joints, true_joints = self.joints(recon), self.joints(target)
        self.mpjpe.update(pred_joints, true_joints, lengths)
        self.pa_mpjpe.update(pred_joints, true_joints, lengths)
        long_enough = lengths >= 3  # an acceleration needs three frames
        if bool(long_enough.any()):
            self.accl.update(pred_joints[long_enough], true_joints[long_enough], lengths[long_enough])
        self.codes.update(indices)

    def compute(self) -> dict[str, torch.Tensor]:
        """The scalars to log; the code histogram of the same pass is kept in `last_code_counts`."""
        perplexity, used, counts = self.codes.compute()
        self.last_code_counts = counts.detach().cpu().numpy()
        return {
            "mpjpe": self.mpjpe.compute(),
            "pa_mpjpe": self.pa_mpjpe.compute(),
            "accl": self.accl.compute(),
            "perplexity": perplexity,
            "used_codes": used,
        }

    def reset(self) -> None:
        for metric in (self.mpjpe, self.pa_mpjpe, self.accl, self.codes):
            metric.reset()


def save_code_histogram(counts: np.ndarray, path: Path, title: str) -> Path:
    """Bar chart of code usage (codes sorted by index) as a PNG."""
    matplotlib.use("Agg")

    fig = Figure(figsize=(6, 2.5), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    ax.bar(np.arange(len(counts)), counts, width=1.0, color="#3b6ea8")
    ax.set_xlabel("code index")
    ax.set_ylabel("uses")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    return path


def save_reconstruction(truth: np.ndarray, recon: np.ndarray, path: Path, skeleton: str, caption: str) -> Path:
    """Film strip of a motion (top row) and its reconstruction (bottom row), joints (T, J, 3)."""
    return render_filmstrip(
        [truth, recon], path, num_frames=6, captions=[f"{caption}: ground truth", "reconstruction"], skeleton=skeleton
    )
