"""EMA vector quantizer with first-batch codebook seeding and dead-code reset.

All of its state is registered buffers (codebook, EMA cluster sizes, EMA sums, initialised flag),
so it travels in `state_dict()` and a resumed tokenizer keeps its codebook (the reference
implementation lost the EMA state and re-seeded on resume).

Training step, in order (only in `train()` mode, under `torch.no_grad`):
1. First step only: seed the codebook from rank 0's latents (k-means++ D^2 seeding or a uniform
   random pick), broadcast it to every rank.
2. Assign each latent to its nearest code (squared Euclidean distance, float32).
3. Sum per-code counts and latent sums over the batch, all-reduce them over ranks, fold them
   into the EMAs and set each code to its EMA mean (Laplace-smoothed counts).
4. Codes whose EMA usage is below `dead_code_threshold` are replaced by random latents of
   rank 0's batch, broadcast to every rank.
The output of a step is quantised with the codebook as it was before that step's update.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from mgpt.devices import rank_world
from mgpt.vq.config import CODEBOOK_INITS, RESET_POLICIES, VQConfig
from mgpt.vq.distributed import all_reduce_sum_, broadcast_from_rank0_
from mgpt.vq.errors import VQConfigError, VQInputError


@dataclass
class QuantizerOutput:
    quantized: torch.Tensor  # (N, C) straight-through: forward = code, gradient -> latent
    indices: torch.Tensor  # (N,) long
    # (N, C) float32, detached: the vectors this step quantised to (before this step's update).
    codes: torch.Tensor
    commit_loss: torch.Tensor  # scalar, mean squared distance of valid latents to their codes
    perplexity: torch.Tensor  # scalar, exp(entropy) of the code usage of this rank's batch
    used_codes: torch.Tensor  # scalar long, distinct codes used by this rank's batch
    # Codes with EMA usage >= threshold: in training counted after the EMA update and before the
    # reset (the revived codes are not counted); in eval the current state.
    active_codes: torch.Tensor
    reset_codes: torch.Tensor  # scalar long, codes revived by this step (0 outside training)


def kmeans_plus_plus_seeds(rows: torch.Tensor, k: int) -> torch.Tensor:
    """k rows picked by k-means++ D^2 sampling (each pick favours rows far from earlier picks).

    When every row is already a pick (fewer distinct rows than k) the rest are uniform picks;
    the duplicates lose every assignment tie and are revived by the dead-code reset.
    """
    num_rows = rows.shape[0]
    picks = torch.empty(k, dtype=torch.long, device=rows.device)
    picks[0] = torch.randint(num_rows, (1,), device=rows.device)
    nearest_sq = (rows - rows[picks[0]]).pow(2).sum(1)
    for i in range(1, k):
        total = nearest_sq.sum()
        if total.item() > 0.0:
            picks[i] = torch.multinomial(nearest_sq / total, 1)
        else:
            picks[i] = torch.randint(num_rows, (1,), device=rows.device)
        nearest_sq = torch.minimum(nearest_sq, (rows - rows[picks[i]]).pow(2).sum(1))
    return rows[picks].clone()


def random_rows(rows: torch.Tensor, k: int) -> torch.Tensor:
    """k rows picked uniformly, without replacement when there are enough rows."""
    num_rows = rows.shape[0]
    if num_rows >= k:
        picks = torch.randperm(num_rows, device=rows.device)[:k]
    else:
        picks = torch.randint(num_rows, (k,), device=rows.device)
    return rows[picks].clone()


class EMAVectorQuantizer(nn.Module):
    def __init__(
        self,
        codebook_size: int,
        code_dim: int,
        decay: float = 0.99,
        eps: float = 1e-5,
        codebook_init: str = "kmeans++",
        init_max_rows: int = 16384,
        reset_policy: str = "random_latent",
        dead_code_threshold: float = 1.0,
    ) -> None:
        super().__init__()
        if codebook_init not in CODEBOOK_INITS:
            raise VQConfigError(f"codebook_init={codebook_init!r}; use one of {CODEBOOK_INITS}")
        if reset_policy not in RESET_POLICIES:
            raise VQConfigError(f"reset_policy={reset_policy!r}; use one of {RESET_POLICIES}")
        self.codebook_size = codebook_size
        self.code_dim = code_dim
        self.decay = decay
        self.eps = eps
        self.codebook_init = codebook_init
        self.init_max_rows = init_max_rows
        self.reset_policy = reset_policy
        self.dead_code_threshold = dead_code_threshold
        # A placeholder until the first training batch seeds the codebook.
        bound = 1.0 / codebook_size
        self.register_buffer("codebook", torch.empty(codebook_size, code_dim).uniform_(-bound, bound))
        self.register_buffer("ema_cluster_size", torch.ones(codebook_size))
        self.register_buffer("ema_embed_sum", self.codebook.clone())
        self.register_buffer("initialised", torch.tensor(False))

    @classmethod
    def from_config(cls, cfg: VQConfig) -> EMAVectorQuantizer:
        return cls(
            codebook_size=cfg.codebook_size,
            code_dim=cfg.code_dim,
            decay=cfg.ema_decay,
            eps=cfg.ema_eps,
            codebook_init=cfg.codebook_init,
            init_max_rows=cfg.init_max_rows,
            reset_policy=cfg.reset_policy,
            dead_code_threshold=cfg.dead_code_threshold,
        )

    @property
    def is_initialised(self) -> bool:
        return bool(self.initialised.item())

    def active_codes(self) -> torch.Tensor:
        """Codes whose EMA usage is at or above the dead-code threshold (identical on all ranks)."""
        return (self.ema_cluster_size >= self.dead_code_threshold).sum()

    def nearest_codes(self, latents: torch.Tensor) -> torch.Tensor:
        """(N, C) latents -> (N,) index of the nearest code (squared Euclidean, float32)."""
        rows = latents.detach().float()
        distances = (
            rows.pow(2).sum(1, keepdim=True) - 2.0 * rows @ self.codebook.t() + self.codebook.pow(2).sum(1)[None, :]
        )
        return distances.argmin(1)

    def lookup(self, indices: torch.Tensor) -> torch.Tensor:
        """Codes of `indices` (any shape) -> (*indices.shape, C)."""
        return F.embedding(indices, self.codebook)

    def forward(self, latents: torch.Tensor, valid: torch.Tensor | None = None) -> QuantizerOutput:
        """latents (N, C); valid (N,) bool marks the rows that count (padding rows do not)."""
        valid = checked_rows(latents, valid, self.code_dim)
        with torch.autocast(device_type=latents.device.type, enabled=False):
            rows = latents.float()
            if self.training:
                with torch.no_grad():
                    if not self.is_initialised:
                        self._seed_codebook(rows[valid])
            indices = self.nearest_codes(rows)
            codes = self.lookup(indices)
            valid_rows, valid_indices = rows[valid], indices[valid]
            commit_loss = F.mse_loss(valid_rows, codes[valid].detach()) if valid_rows.shape[0] > 0 else rows.sum() * 0.0
            counts = torch.bincount(valid_indices, minlength=self.codebook_size).float()
            perplexity, used = usage_stats(counts)
            reset = torch.zeros((), dtype=torch.long, device=rows.device)
            if self.training and self.is_initialised:
                with torch.no_grad():
                    active = self._ema_update(valid_rows.detach(), valid_indices, counts.clone())
                    reset = self._reset_dead_codes(valid_rows.detach())
            else:
                active = self.active_codes()
            quantized = rows + (codes - rows).detach()
        return QuantizerOutput(
            quantized=quantized.to(latents.dtype),
            indices=indices,
            codes=codes.detach(),
            commit_loss=commit_loss,
            perplexity=perplexity,
            used_codes=used,
            active_codes=active,
            reset_codes=reset,
        )

    def _seed_codebook(self, rows: torch.Tensor) -> None:
        # Every rank must agree on whether seeding happens this step: rank 0 decides.
        available = broadcast_from_rank0_(torch.tensor([rows.shape[0]], dtype=torch.long, device=rows.device))
        if available.item() == 0:
            return
        seeds = torch.empty_like(self.codebook)
        if rank_world()[0] == 0:
            if rows.shape[0] > self.init_max_rows:
                rows = rows[torch.randperm(rows.shape[0], device=rows.device)[: self.init_max_rows]]
            if self.codebook_init == "kmeans++":
                seeds = kmeans_plus_plus_seeds(rows, self.codebook_size)
            else:
                seeds = random_rows(rows, self.codebook_size)
        broadcast_from_rank0_(seeds)
        self.codebook.copy_(seeds)
        self.ema_embed_sum.copy_(seeds)
        self.ema_cluster_size.fill_(1.0)
        self.initialised.fill_(True)

    def _ema_update(self, rows: torch.Tensor, indices: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        """Fold this step's (all-reduced) statistics in; returns the count of active codes."""
        sums = torch.zeros_like(self.codebook).index_add_(0, indices, rows)
        # Summed over ranks, so every rank folds in the same statistics.
        all_reduce_sum_(counts)
        all_reduce_sum_(sums)
        self.ema_cluster_size.mul_(self.decay).add_(counts, alpha=1.0 - self.decay)
        self.ema_embed_sum.mul_(self.decay).add_(sums, alpha=1.0 - self.decay)
        total = self.ema_cluster_size.sum()
        smoothed = (self.ema_cluster_size + self.eps) / (total + self.codebook_size * self.eps) * total
        self.codebook.copy_(self.ema_embed_sum / smoothed[:, None])
        return self.active_codes()

    def _reset_dead_codes(self, rows: torch.Tensor) -> torch.Tensor:
        """Replace dead codes by random latents of rank 0's batch; returns how many."""
        none_reset = torch.zeros((), dtype=torch.long, device=rows.device)
        if self.reset_policy == "none":
            return none_reset
        dead = self.ema_cluster_size < self.dead_code_threshold
        num_dead = int(dead.sum().item())  # the EMAs are identical on all ranks, so is this
        if num_dead == 0:
            return none_reset
        candidates = self.codebook[dead].clone()
        if rank_world()[0] == 0 and rows.shape[0] > 0:
            candidates = random_rows(rows, num_dead)
        broadcast_from_rank0_(candidates)
        # A revived code starts at the threshold's usage: it keeps its place only if it wins
        # latents before its EMA usage decays below the threshold again.
        revived_usage = max(self.dead_code_threshold, 1.0)
        self.codebook[dead] = candidates
        self.ema_embed_sum[dead] = candidates * revived_usage
        self.ema_cluster_size[dead] = revived_usage
        return torch.tensor(num_dead, device=rows.device)


def checked_rows(latents: torch.Tensor, valid: torch.Tensor | None, code_dim: int) -> torch.Tensor:
    """The row mask every quantizer's forward takes (all rows when None), after checking that the
    latents are (N, code_dim)."""
    if latents.dim() != 2 or latents.shape[1] != code_dim:
        raise VQInputError(f"quantizer expects latents of shape (N, {code_dim}), got {tuple(latents.shape)}")
    if valid is None:
        return torch.ones(latents.shape[0], dtype=torch.bool, device=latents.device)
    return valid


def usage_stats(counts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    total = counts.sum()
    probs = counts / total.clamp(min=1.0)
    entropy = -(probs * torch.log(probs.clamp(min=1e-12))).sum()
    return entropy.exp(), (counts > 0).sum()
