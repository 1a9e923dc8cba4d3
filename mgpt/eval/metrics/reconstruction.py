"""Reconstruction errors on joint positions: MPJPE, PA-MPJPE (after Procrustes) and ACCL."""

from __future__ import annotations

import torch

from mgpt.eval.metrics.completion import RunningMean, frame_errors, valid_lengths
from mgpt.motion.skeleton import METRES_PER_UNIT, get_skeleton


def joints_scale_to_mm(skeleton: str) -> float:
    """Millimetres per joint unit of `skeleton` (KIT-ML stores millimetres, HumanML3D metres)."""
    return 1000.0 * METRES_PER_UNIT[get_skeleton(skeleton).units]


def procrustes_align(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Align each (J, 3) pose of pred (..., J, 3) to target by the best similarity transform.

    Scale, rotation (no reflection) and translation minimising the squared joint error
    (Umeyama's closed form via the SVD of the cross-covariance).
    """
    mu_p, mu_t = pred.mean(-2, keepdim=True), target.mean(-2, keepdim=True)
    p0, t0 = pred - mu_p, target - mu_t
    cross = p0.transpose(-1, -2) @ t0  # (..., 3, 3) = sum_j p_j t_j^T
    u, s, vh = torch.linalg.svd(cross)
    v = vh.transpose(-1, -2)
    # Flip the last axis when the best orthogonal map would be a reflection.
    sign = torch.sign(torch.linalg.det(v @ u.transpose(-1, -2)))
    fix = torch.ones_like(s)
    fix[..., -1] = sign
    rotation = v @ torch.diag_embed(fix) @ u.transpose(-1, -2)
    var_p = (p0**2).sum((-1, -2)).clamp_min(torch.finfo(pred.dtype).tiny)
    scale = (s * fix).sum(-1) / var_p
    return scale[..., None, None] * p0 @ rotation.transpose(-1, -2) + mu_t


class _FrameMean(RunningMean):
    """Mean over all valid frames of all samples (every frame weighs the same)."""

    def _add(self, errors: torch.Tensor, lengths: torch.Tensor) -> None:
        mask = torch.arange(errors.shape[1], device=errors.device) < lengths.to(errors.device).unsqueeze(1)
        self.total += (errors * mask).sum()
        self.count += int(mask.sum())


class MPJPE(_FrameMean):
    """Mean per-joint position error; with align_root, both poses are first moved to their root joint."""

    def __init__(self, align_root: bool = True, root: int = 0, scale: float = 1.0, **kwargs: object) -> None:
        super().__init__(scale=scale, **kwargs)
        self.align_root, self.root = align_root, root

    def update(self, pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor | None = None) -> None:
        if self.align_root:
            pred = pred - pred[..., self.root : self.root + 1, :]
            target = target - target[..., self.root : self.root + 1, :]
        errors = frame_errors(pred, target)
        self._add(errors, valid_lengths(lengths, errors.shape[0], errors.shape[1]))


class PAMPJPE(_FrameMean):
    """MPJPE after aligning every predicted pose to its target by scale, rotation and translation."""

    def update(self, pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor | None = None) -> None:
        frame_errors(pred, target)  # shape check before the SVD
        errors = frame_errors(procrustes_align(pred.double(), target.double()), target)
        self._add(errors, valid_lengths(lengths, errors.shape[0], errors.shape[1]))


class AccelerationError(_FrameMean):
    """ACCL: mean joint L2 distance between second differences x[t+1] - 2x[t] + x[t-1]."""

    def update(self, pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor | None = None) -> None:
        frame_errors(pred, target)
        lengths = valid_lengths(lengths, pred.shape[0], pred.shape[1], minimum=3)

        def accel(x: torch.Tensor) -> torch.Tensor:
            return x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]

        self._add(frame_errors(accel(pred), accel(target)), lengths - 2)
