"""Residual vector quantization: EMA codebooks applied one after another to what is left.

Layer 0 quantises the latent, layer i the residual the layers before it left; the decoder gets
the sum of the chosen codes. Each layer is an EMAVectorQuantizer with all of its behaviour
(first-batch seeding, EMA update all-reduced over ranks, dead-code reset) on its own residuals.

One integer per time step, as for the other quantizers: the layer indices are the digits of a
mixed-radix code (layer 0 the least significant), so the LM's motion vocabulary is the product
of the layer sizes and token shards, the LM and the bundle need no change. This is the
"flattened" choice (the LM predicts all layers' codes of a step at once) in its cheapest form:
no longer sequences, no residual head; its cost is that the vocabulary grows as the product of
the layer sizes, so at a given vocabulary each layer is small (512 = 32 x 16).

Quantizer dropout: with probability `dropout`, a training step (once every layer is seeded)
quantises with only the first n layers, n uniform in 1..layers-1 and drawn on rank 0 so that
every rank updates the same layers. The indices of the skipped layers are still reported
(nearest codes, no update), so the code statistics always describe whole codes.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from mgpt.devices import rank_world
from mgpt.vq.config import VQConfig
from mgpt.vq.distributed import broadcast_from_rank0_
from mgpt.vq.errors import VQConfigError
from mgpt.vq.quantizer import EMAVectorQuantizer, QuantizerOutput, checked_rows, usage_stats


class ResidualVectorQuantizer(nn.Module):
    def __init__(self, codebook_sizes: list[int], code_dim: int, dropout: float = 0.2, **ema: object) -> None:
        super().__init__()
        if len(codebook_sizes) == 0 or any(int(k) < 1 for k in codebook_sizes):
            raise VQConfigError(f"RVQ layer sizes must be a non-empty list of integers >= 1, got {codebook_sizes}")
        if not 0.0 <= dropout <= 1.0:
            raise VQConfigError(f"RVQ dropout must be in [0, 1], got {dropout}")
        self.codebook_sizes = [int(k) for k in codebook_sizes]
        self.code_dim = code_dim
        self.dropout = dropout
        self.codebook_size = math.prod(self.codebook_sizes)
        self.layers = nn.ModuleList(EMAVectorQuantizer(k, code_dim, **ema) for k in self.codebook_sizes)
        self._strides = [math.prod(self.codebook_sizes[:i]) for i in range(len(self.codebook_sizes))]

    @classmethod
    def from_config(cls, cfg: VQConfig) -> ResidualVectorQuantizer:
        return cls(
            cfg.rvq_codebook_sizes,
            cfg.code_dim,
            dropout=cfg.rvq_dropout,
            decay=cfg.ema_decay,
            eps=cfg.ema_eps,
            codebook_init=cfg.codebook_init,
            init_max_rows=cfg.init_max_rows,
            reset_policy=cfg.reset_policy,
            dead_code_threshold=cfg.dead_code_threshold,
        )

    @property
    def is_initialised(self) -> bool:
        return all(layer.is_initialised for layer in self.layers)

    def active_codes(self) -> torch.Tensor:
        """Whole codes whose every layer code is active: the product of the layers' counts."""
        counts = [layer.active_codes() for layer in self.layers]
        return torch.stack(counts).prod()

    def join(self, layer_indices: list[torch.Tensor]) -> torch.Tensor:
        """One index tensor per layer -> the mixed-radix codes."""
        return sum(idx * stride for idx, stride in zip(layer_indices, self._strides))

    def split(self, codes: torch.Tensor) -> list[torch.Tensor]:
        """Codes (any shape) -> one index tensor per layer; the inverse of join."""
        return [(codes // stride) % k for stride, k in zip(self._strides, self.codebook_sizes)]

    def nearest_codes(self, latents: torch.Tensor) -> torch.Tensor:
        residual = latents.detach().float()
        picked = []
        for layer in self.layers:
            idx = layer.nearest_codes(residual)
            residual = residual - layer.lookup(idx)
            picked.append(idx)
        return self.join(picked)

    def lookup(self, indices: torch.Tensor) -> torch.Tensor:
        return sum(layer.lookup(idx) for layer, idx in zip(self.layers, self.split(indices)))

    def _layers_this_step(self, device: torch.device) -> int:
        count = len(self.layers)
        if not self.training or count == 1 or self.dropout == 0.0 or not self.is_initialised:
            return count
        chosen = torch.tensor([count], dtype=torch.long, device=device)
        if rank_world()[0] == 0 and torch.rand(()).item() < self.dropout:
            chosen.fill_(int(torch.randint(1, count, ()).item()))
        return int(broadcast_from_rank0_(chosen).item())

    def forward(self, latents: torch.Tensor, valid: torch.Tensor | None = None) -> QuantizerOutput:
        valid = checked_rows(latents, valid, self.code_dim)
        used_layers = self._layers_this_step(latents.device)
        with torch.autocast(device_type=latents.device.type, enabled=False):
            rows = latents.float()
            # Keeps the gradient to the latents: each layer's commitment pulls the encoder.
            residual = rows
            total = torch.zeros_like(rows)
            commit = rows.sum() * 0.0
            picked: list[torch.Tensor] = []
            resets = torch.zeros((), dtype=torch.long, device=rows.device)
            for i, layer in enumerate(self.layers):
                if i < used_layers:
                    out = layer(residual, valid)
                    idx, codes = out.indices, out.codes
                    commit = commit + out.commit_loss
                    resets = resets + out.reset_codes
                    total = total + codes
                else:
                    idx = layer.nearest_codes(residual)
                    codes = layer.lookup(idx).detach()
                residual = residual - codes
                picked.append(idx)
            indices = self.join(picked)
            quantized = rows + (total - rows).detach()
        counts = torch.bincount(indices[valid], minlength=self.codebook_size).float()
        perplexity, used = usage_stats(counts)
        return QuantizerOutput(
            quantized=quantized.to(latents.dtype),
            indices=indices,
            codes=total.detach(),
            commit_loss=commit,
            perplexity=perplexity,
            used_codes=used,
            active_codes=self.active_codes(),
            reset_codes=resets,
        )
