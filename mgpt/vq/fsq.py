"""Finite scalar quantization (Mentzer et al., 2023): a fixed grid instead of a learnt codebook.

A linear layer maps each latent to d = len(levels) scalars; scalar i is squashed into a range of
levels[i] integers (tanh), rounded (straight-through: the gradient passes the rounding as
identity) and scaled to [-1, 1]; a second linear layer maps the d grid values back to the
latent size for the decoder. The grid point is one integer code, its digits in mixed radix
(dimension 0 is the least significant digit), so there are prod(levels) codes, all reachable by
construction: no codebook, no EMA state, no dead codes to reset.

Written here rather than taken from vector-quantize-pytorch: the module is a few lines, and the
library would add einops/einx dependencies and its own (un-masked) usage statistics, while this
one keeps the padding mask and the QuantizerOutput of the EMA quantizer.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from mgpt.vq.config import VQConfig
from mgpt.vq.errors import VQConfigError
from mgpt.vq.quantizer import QuantizerOutput, checked_rows, usage_stats

# Keeps tanh's open range just wide enough that the outermost level survives rounding.
_BOUND_EPS = 1e-3


class FiniteScalarQuantizer(nn.Module):
    def __init__(self, levels: list[int], code_dim: int) -> None:
        super().__init__()
        if len(levels) == 0 or any(int(level) < 2 for level in levels):
            raise VQConfigError(f"FSQ levels must be a non-empty list of integers >= 2, got {levels}")
        self.levels = [int(level) for level in levels]
        self.code_dim = code_dim
        self.codebook_size = math.prod(self.levels)
        self.project_in = nn.Linear(code_dim, len(self.levels))
        self.project_out = nn.Linear(len(self.levels), code_dim)
        levels_t = torch.tensor(self.levels, dtype=torch.long)
        basis = torch.cumprod(torch.cat([torch.ones(1, dtype=torch.long), levels_t[:-1]]), 0)
        # Constants of the grid, not state: rebuilt from the config, never saved.
        self.register_buffer("_levels", levels_t, persistent=False)
        self.register_buffer("_basis", basis, persistent=False)

    @classmethod
    def from_config(cls, cfg: VQConfig) -> FiniteScalarQuantizer:
        return cls(cfg.fsq_levels, cfg.code_dim)

    @property
    def is_initialised(self) -> bool:
        return True  # the grid is fixed: every code means something from the first step on

    def active_codes(self) -> torch.Tensor:
        return torch.tensor(self.codebook_size, device=self._levels.device)

    def _half_width(self) -> torch.Tensor:
        return (self._levels // 2).float()

    def _bound(self, z: torch.Tensor) -> torch.Tensor:
        """Squash each scalar into [-(L // 2), (L - 1) - L // 2] before rounding (even L: one
        more level below zero than above, so the grid is L integers wide)."""
        levels = self._levels.float()
        half = (levels - 1.0) * (1.0 + _BOUND_EPS) / 2.0
        offset = (self._levels % 2 == 0).float() * 0.5
        shift = torch.atanh(offset / half)
        return torch.tanh(z + shift) * half - offset

    def _grid(self, latents: torch.Tensor) -> torch.Tensor:
        """(N, C) latents -> (N, d) straight-through rounded grid integers (as floats)."""
        bounded = self._bound(self.project_in(latents.float()))
        return bounded + (torch.round(bounded) - bounded).detach()

    def grid_to_codes(self, grid: torch.Tensor) -> torch.Tensor:
        """(..., d) grid integers -> (...,) mixed-radix codes."""
        digits = torch.round(grid).long() + self._levels // 2
        return (digits * self._basis).sum(-1)

    def codes_to_grid(self, codes: torch.Tensor) -> torch.Tensor:
        """(...,) codes -> (..., d) grid integers (as floats); the inverse of grid_to_codes."""
        digits = (codes.long()[..., None] // self._basis) % self._levels
        return (digits - self._levels // 2).float()

    def nearest_codes(self, latents: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.grid_to_codes(self._grid(latents))

    def lookup(self, indices: torch.Tensor) -> torch.Tensor:
        """Codes (any shape) -> (*indices.shape, C), what the decoder receives for them."""
        return self.project_out(self.codes_to_grid(indices) / self._half_width())

    def forward(self, latents: torch.Tensor, valid: torch.Tensor | None = None) -> QuantizerOutput:
        valid = checked_rows(latents, valid, self.code_dim)
        with torch.autocast(device_type=latents.device.type, enabled=False):
            grid = self._grid(latents)
            indices = self.grid_to_codes(grid.detach())
            quantized = self.project_out(grid / self._half_width())
        counts = torch.bincount(indices[valid], minlength=self.codebook_size).float()
        perplexity, used = usage_stats(counts)
        zero = torch.zeros((), dtype=torch.long, device=latents.device)
        return QuantizerOutput(
            quantized=quantized.to(latents.dtype),
            indices=indices,
            codes=quantized.detach().float(),
            # Nothing to commit to: the grid does not move and the encoder is bounded by tanh.
            commit_loss=latents.float().sum() * 0.0,
            perplexity=perplexity,
            used_codes=used,
            active_codes=self.active_codes(),
            reset_codes=zero,
        )
