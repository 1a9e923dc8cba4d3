"""Validation of the tokenizer on whole motions: joint errors, codebook usage and two pictures.

Joint errors use the eval room's torchmetrics (mgpt.eval.metrics.reconstruction), so the
tokenizer is judged by the same code as the benchmark tables. Codebook usage is a histogram of
the codes over the whole validation set (summed over ranks), from which the perplexity
exp(entropy) and the number of used codes follow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn
from torchmetrics import Metric

from mgpt.eval.metrics.reconstruction import MPJPE, PAMPJPE, AccelerationError
from mgpt.motion.features import features_to_joints_torch
from mgpt.motion.normalizer import Normalizer

# KIT-ML joints are stored in millimetres, HumanML3D joints in metres.
MM_PER_UNIT = {"kit": 1.0}


def joints_scale_to_mm(skeleton: str) -> float:
    return MM_PER_UNIT.get(skeleton, 1000.0)


class CodeUsage(Metric):
    """Histogram of code indices; `compute` gives (perplexity, used codes)."""

    full_state_update = False

    def __init__(self, codebook_size: int, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.codebook_size = codebook_size
        self.add_state("counts", torch.zeros(codebook_size, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, indices: torch.Tensor) -> None:
        """indices: any shape; negative entries (padding) are ignored."""
        valid = indices[indices >= 0].reshape(-1)
        self.counts += torch.bincount(valid, minlength=self.codebook_size).to(self.counts)

    def compute(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(perplexity, used codes, the histogram itself), all over every rank's updates."""
        total = self.counts.sum().clamp_min(1.0)
        probs = self.counts / total
        entropy = -(probs * torch.log(probs.clamp_min(1e-12))).sum()
        return entropy.exp().float(), (self.counts > 0).sum().float(), self.counts.clone()


class ReconstructionMetrics(nn.Module):
    """Denormalise features, recover joints and feed MPJPE, PA-MPJPE and ACCL (all in mm)."""

    def __init__(self, normalizer: Normalizer, skeleton: str, codebook_size: int) -> None:
        super().__init__()
        self.skeleton = skeleton
        scale = joints_scale_to_mm(skeleton)
        self.register_buffer("mean", torch.as_tensor(normalizer.mean, dtype=torch.float32), persistent=False)
        self.register_buffer("scale", torch.as_tensor(np.maximum(normalizer.std, normalizer.eps), dtype=torch.float32),
                             persistent=False)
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
        return {"mpjpe": self.mpjpe.compute(), "pa_mpjpe": self.pa_mpjpe.compute(), "accl": self.accl.compute(),
                "perplexity": perplexity, "used_codes": used}

    def reset(self) -> None:
        for metric in (self.mpjpe, self.pa_mpjpe, self.accl, self.codes):
            metric.reset()


def save_code_histogram(counts: np.ndarray, path: Path, title: str) -> Path:
    """Bar chart of code usage (codes sorted by index) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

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
    from mgpt.render import render_filmstrip

    return render_filmstrip([truth, recon], path, num_frames=6, captions=[f"{caption}: ground truth", "reconstruction"],
                            skeleton=skeleton)
