"""Motion encoder: (B, D, T) features -> (B, code_dim, T / 2**down_t) latents."""

from __future__ import annotations

import torch
from torch import nn

from mgpt.vq.config import VQConfig
from mgpt.vq.layers import ResidualStack, frame_mask, make_activation


class MotionEncoder(nn.Module):
    """conv3 -> [stride-2 conv4 -> dilated residual stack] x down_t -> conv3 to code_dim."""

    def __init__(self, cfg: VQConfig) -> None:
        super().__init__()
        self.down_t = cfg.down_t
        self.conv_in = nn.Conv1d(cfg.feature_dim, cfg.width, 3, padding=1)
        self.act_in = make_activation(cfg.activation)
        # Kernel 4, stride 2, padding 1 halves an even length exactly.
        self.downs = nn.ModuleList(nn.Conv1d(cfg.width, cfg.width, 4, stride=2, padding=1) for _ in range(cfg.down_t))
        self.stacks = nn.ModuleList(
            ResidualStack(cfg.width, cfg.depth, cfg.dilation_growth, cfg.activation, cfg.norm, reverse=False)
            for _ in range(cfg.down_t)
        )
        self.conv_out = nn.Conv1d(cfg.width, cfg.code_dim, 3, padding=1)

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """x: (B, feature_dim, T), T and every length a multiple of 2**down_t."""
        mask = frame_mask(lengths, x.shape[-1])
        h = self.act_in(self.conv_in(x * mask))
        for level, (down, stack) in enumerate(zip(self.downs, self.stacks), start=1):
            h = down(h * mask)
            mask = frame_mask(lengths // 2**level, h.shape[-1])
            h = stack(h * mask, mask)
        return self.conv_out(h * mask) * mask
