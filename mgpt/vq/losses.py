"""Training losses of the tokenizer: masked smooth-L1 reconstruction, a joint-position term, a
heading term and the commitment term (the codebook itself learns by EMA, so there is no embedding
loss).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from mgpt.vq.config import VQConfig
from mgpt.vq.errors import VQConfigError


def num_joints_for_feature_dim(feature_dim: int) -> int:
    """J of the HumanML3D-style layout: D = 4 + 3(J-1) + 6(J-1) + 3J + 4 = 12J - 1.

    263 -> 22 joints (HumanML3D), 251 -> 21 joints (KIT-ML).
    """
    if (feature_dim + 1) % 12 != 0 or feature_dim < 23:
        raise VQConfigError(
            f"feature_dim={feature_dim} is not a HumanML3D-style layout (12 * joints - 1, e.g. "
            "263 or 251), so the joint-position slice is unknown; set w_joints=0 for other data"
        )
    return (feature_dim + 1) // 12


def joint_position_slice(feature_dim: int) -> slice:
    """The root-relative joint positions ("ric", joints 1..J-1) inside a feature frame.

    Equals the layout of mgpt.motion's features: after root angular velocity (1), root linear
    velocity (2) and root height (1) come 3 * (J - 1) position dims: 4:67 for 263-d, 4:64 for 251-d.
    """
    joints = num_joints_for_feature_dim(feature_dim)
    return slice(4, 4 + 3 * (joints - 1))


def masked_smooth_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean smooth-L1 over the valid frames (mask (B, T) bool) and all dims of (B, T, D) tensors."""
    per_element = F.smooth_l1_loss(pred, target, reduction="none")
    weights = mask.to(per_element.dtype).unsqueeze(-1)
    denominator = (weights.sum() * per_element.shape[-1]).clamp(min=1.0)
    return (per_element * weights).sum() / denominator


# The root's angular velocity in every HumanML3D-style layout (mgpt.motion's features).
HEADING = slice(0, 1)


class VQLoss:
    """Weighted sum of the four terms; returns every term so the task can log them."""

    def __init__(self, cfg: VQConfig) -> None:
        self.w_features = cfg.w_features
        self.w_joints = cfg.w_joints
        self.w_heading = cfg.w_heading
        self.w_commit = cfg.w_commit
        self.joints = joint_position_slice(cfg.feature_dim) if cfg.w_joints > 0 else None

    def __call__(
        self,
        recon: torch.Tensor,
        target: torch.Tensor,
        mask: torch.Tensor,
        commit_loss: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        loss_features = masked_smooth_l1(recon, target, mask)
        if self.joints is not None:
            loss_joints = masked_smooth_l1(recon[..., self.joints], target[..., self.joints], mask)
        else:
            loss_joints = loss_features.new_zeros(())
        loss_heading = masked_smooth_l1(recon[..., HEADING], target[..., HEADING], mask)
        loss = (
            self.w_features * loss_features
            + self.w_joints * loss_joints
            + self.w_heading * loss_heading
            + self.w_commit * commit_loss
        )
        return {
            "loss": loss,
            "loss_features": loss_features.detach(),
            "loss_joints": loss_joints.detach(),
            "loss_heading": loss_heading.detach(),
            "loss_commit": commit_loss.detach(),
        }
