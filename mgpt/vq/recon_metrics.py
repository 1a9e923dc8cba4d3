"""Reconstruction metrics of the tokenizer: MPJPE, PA-MPJPE and acceleration error.

Inputs are joint positions (B, T, J, 3) of prediction and ground truth and lengths (B,) in
frames; frames past a clip's length are ignored. Each function returns one value per clip
(B,): the mean over that clip's valid frames and its joints, multiplied by `to_mm` (1000 for
HumanML3D joints in metres, 1 for KIT-ML joints already in millimetres). A dataset figure is the
mean over clips, which is how the field reports these numbers; summing the per-clip values and
counting clips also makes the figure exact under DDP (sum and count are all-reduced).

Kept here (not in mgpt/eval/) because the eval room belongs to another part of the project;
the lead may move it into mgpt/eval/metrics/.
"""

from __future__ import annotations

import torch

from mgpt.vq.errors import VQInputError


def _check(pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    if pred.shape != target.shape or pred.dim() != 4 or pred.shape[-1] != 3:
        raise VQInputError(
            f"joints must both be (B, T, J, 3), got {tuple(pred.shape)} and {tuple(target.shape)}"
        )
    lengths = torch.as_tensor(lengths, device=pred.device).to(torch.long)
    if lengths.shape != (pred.shape[0],) or bool(((lengths < 1) | (lengths > pred.shape[1])).any()):
        raise VQInputError(f"lengths {lengths.tolist()} must be in [1, {pred.shape[1]}] per clip")
    return lengths


def _mean_over_frames(per_frame: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """(B, T) values -> (B,) mean over the first lengths[b] frames."""
    valid = torch.arange(per_frame.shape[1], device=per_frame.device)[None, :] < lengths[:, None]
    return (per_frame * valid).sum(1) / lengths.clamp(min=1).to(per_frame.dtype)


def mpjpe(
    pred: torch.Tensor,
    target: torch.Tensor,
    lengths: torch.Tensor,
    to_mm: float = 1000.0,
    root_aligned: bool = True,
    root: int = 0,
) -> torch.Tensor:
    """Mean per-joint position error per clip (B,). With `root_aligned` both skeletons are
    moved so that joint `root` is at the origin of every frame first (the usual protocol: the
    global trajectory is judged by other metrics)."""
    lengths = _check(pred, target, lengths)
    if root_aligned:
        pred = pred - pred[:, :, root : root + 1]
        target = target - target[:, :, root : root + 1]
    per_frame = (pred - target).norm(dim=-1).mean(-1)
    return _mean_over_frames(per_frame, lengths) * to_mm


def procrustes_align(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Best similarity transform (rotation, uniform scale, translation) of each pose of `pred`
    onto `target`; (..., J, 3) -> (..., J, 3). Reflections are excluded."""
    pred64, target64 = pred.double(), target.double()
    mu_pred = pred64.mean(-2, keepdim=True)
    mu_target = target64.mean(-2, keepdim=True)
    x, y = pred64 - mu_pred, target64 - mu_target
    cov = x.transpose(-1, -2) @ y  # (..., 3, 3)
    u, s, vh = torch.linalg.svd(cov)
    # Flip the weakest axis where the best orthogonal map would be a reflection.
    sign = torch.sign(torch.linalg.det(u @ vh))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    flip = torch.ones_like(s)
    flip[..., -1] = sign
    rotation = (u * flip[..., None, :]) @ vh  # maps rows: x @ rotation ~ y
    scale = (s * flip).sum(-1) / x.pow(2).sum((-1, -2)).clamp(min=1e-12)
    aligned = scale[..., None, None] * (x @ rotation) + mu_target
    return aligned.to(pred.dtype)


def pa_mpjpe(
    pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor, to_mm: float = 1000.0
) -> torch.Tensor:
    """MPJPE per clip (B,) after Procrustes-aligning each predicted frame to its target frame."""
    lengths = _check(pred, target, lengths)
    aligned = procrustes_align(pred, target)
    per_frame = (aligned - target).norm(dim=-1).mean(-1)
    return _mean_over_frames(per_frame, lengths) * to_mm


def acceleration_error(
    pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor, to_mm: float = 1000.0
) -> torch.Tensor:
    """Mean per-joint error of the second finite difference x[t-1] - 2 x[t] + x[t+1] (position
    units per frame squared) per clip (B,); a clip of L frames has L - 2 accelerations and must
    have at least 3 frames."""
    lengths = _check(pred, target, lengths)
    if bool((lengths < 3).any()):
        raise VQInputError(f"acceleration error needs clips of >= 3 frames, got {lengths.tolist()}")

    def accel(x: torch.Tensor) -> torch.Tensor:
        return x[:, :-2] - 2.0 * x[:, 1:-1] + x[:, 2:]

    per_frame = (accel(pred) - accel(target)).norm(dim=-1).mean(-1)
    return _mean_over_frames(per_frame, lengths - 2) * to_mm
