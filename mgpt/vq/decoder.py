"""Motion decoder: (B, code_dim, T') quantised latents -> (B, D, T' * 2**down_t) features."""

from __future__ import annotations

import torch
from torch import nn

from mgpt.vq.config import VQConfig
from mgpt.vq.layers import ResidualStack, frame_mask, make_activation


class MotionDecoder(nn.Module):
    """conv3 -> [dilated residual stack -> nearest x2 -> conv3] x down_t -> conv3 -> conv3 to D.

    Nearest-neighbour upsampling followed by a conv avoids the checkerboard artefacts of
    transposed convolutions.
    """

    def __init__(self, cfg: VQConfig) -> None:
        super().__init__()
        self.down_t = cfg.down_t
        self.conv_in = nn.Conv1d(cfg.code_dim, cfg.width, 3, padding=1)
        self.act_in = make_activation(cfg.activation)
        self.stacks = nn.ModuleList(
            ResidualStack(cfg.width, cfg.depth, cfg.dilation_growth, cfg.activation, cfg.norm, reverse=True)
            for _ in range(cfg.down_t)
        )
        self.up_convs = nn.ModuleList(nn.Conv1d(cfg.width, cfg.width, 3, padding=1) for _ in range(cfg.down_t))
        self.conv_mid = nn.Conv1d(cfg.width, cfg.width, 3, padding=1)
        self.act_mid = make_activation(cfg.activation)
        self.conv_out = nn.Conv1d(cfg.width, cfg.feature_dim, 3, padding=1)

    def forward(self, z: torch.Tensor, code_lengths: torch.Tensor) -> torch.Tensor:
        """z: (B, code_dim, T'); returns (B, feature_dim, T' * 2**down_t), zero past each end."""
        mask = frame_mask(code_lengths, z.shape[-1])
        h = self.act_in(self.conv_in(z * mask))
        for level, (stack, up_conv) in enumerate(zip(self.stacks, self.up_convs), start=1):
            h = stack(h * mask, mask)
            h = nn.functional.interpolate(h, scale_factor=2, mode="nearest")
            mask = frame_mask(code_lengths * 2**level, h.shape[-1])
            h = up_conv(h * mask)
        h = self.act_mid(self.conv_mid(h * mask))
        return self.conv_out(h * mask) * mask
