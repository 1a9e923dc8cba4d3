"""Building blocks shared by the encoder and decoder: masked 1-D convs and dilated residual blocks.

Padding rule: every convolution with a kernel wider than 1 reads its input multiplied by the
valid-frame mask of its resolution. A padded clip is then processed exactly as if it were alone
(zeros beyond its end are what a lone clip's conv padding supplies), so batching never changes
the codes of a clip.
"""

from __future__ import annotations

import torch
from torch import nn


def make_activation(name: str) -> nn.Module:
    if name == "relu":
        return nn.ReLU()
    if name == "gelu":
        return nn.GELU()
    if name == "silu":
        return nn.SiLU()
    raise ValueError(f"unknown activation {name!r}")


class ChannelLayerNorm(nn.Module):
    """LayerNorm over the channels of each frame of a (B, C, T) tensor."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x.transpose(1, 2)).transpose(1, 2)


def make_norm(name: str, channels: int) -> nn.Module:
    if name == "none":
        return nn.Identity()
    if name == "layer":
        return ChannelLayerNorm(channels)
    raise ValueError(f"unknown norm {name!r}")


def frame_mask(lengths: torch.Tensor, num_frames: int) -> torch.Tensor:
    """(B, 1, T) float mask, 1 on the first `lengths[b]` frames of row b."""
    steps = torch.arange(num_frames, device=lengths.device)
    return (steps[None, :] < lengths[:, None]).unsqueeze(1).float()


class ResidualBlock(nn.Module):
    """x + conv1x1(act(conv_k3_dilated(act(norm(x))))): the receptive field grows with dilation."""

    def __init__(self, width: int, dilation: int, activation: str, norm: str) -> None:
        super().__init__()
        self.norm = make_norm(norm, width)
        self.act_in = make_activation(activation)
        self.conv_dilated = nn.Conv1d(width, width, 3, padding=dilation, dilation=dilation)
        self.act_mid = make_activation(activation)
        self.conv_mix = nn.Conv1d(width, width, 1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h = self.act_in(self.norm(x))
        h = self.conv_dilated(h * mask)
        h = self.conv_mix(self.act_mid(h))
        return (x + h) * mask


class ResidualStack(nn.Module):
    """`depth` residual blocks with dilations growth**0, growth**1, ... (reversed if asked)."""

    def __init__(self, width: int, depth: int, growth: int, activation: str, norm: str, reverse: bool) -> None:
        super().__init__()
        dilations = [growth**i for i in range(depth)]
        if reverse:
            dilations.reverse()
        self.blocks = nn.ModuleList(ResidualBlock(width, d, activation, norm) for d in dilations)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            x = block(x, mask)
        return x
