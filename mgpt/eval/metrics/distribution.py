"""Distribution metrics on evaluator embeddings: FID, Diversity, MultiModality."""

from __future__ import annotations

import numpy as np
import scipy.linalg
import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from mgpt.eval.metrics.ordering import MetricInputError, index_rows, sort_by_index


def frechet_distance(a: np.ndarray, b: np.ndarray, eps: float = 1e-6) -> float:
    """||mu_a - mu_b||^2 + Tr(S_a + S_b - 2 (S_a S_b)^(1/2)) of two (N, E) sets, in float64."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    mu_a, mu_b = a.mean(0), b.mean(0)
    cov_a, cov_b = np.atleast_2d(np.cov(a, rowvar=False)), np.atleast_2d(np.cov(b, rowvar=False))
    root = scipy.linalg.sqrtm(cov_a @ cov_b)
    if not np.isfinite(root).all():
        # Singular product (fewer samples than dims): regularise both covariances slightly.
        offset = np.eye(cov_a.shape[0]) * eps
        root = scipy.linalg.sqrtm((cov_a + offset) @ (cov_b + offset))
    # sqrtm of a product of PSD matrices is real up to round-off; drop the imaginary noise.
    root = np.real(root)
    return float(((mu_a - mu_b) ** 2).sum() + np.trace(cov_a) + np.trace(cov_b) - 2.0 * np.trace(root))


class FrechetDistance(Metric):
    """FID between real and generated embeddings (mean and covariance of each set)."""

    full_state_update = False
    higher_is_better = False

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.add_state("real", [], dist_reduce_fx="cat")
        self.add_state("generated", [], dist_reduce_fx="cat")

    def update(self, real: torch.Tensor | None = None, generated: torch.Tensor | None = None) -> None:
        """Add (N, E) real and/or generated embeddings (the two sets may grow at different rates)."""
        for name, emb in (("real", real), ("generated", generated)):
            if emb is None:
                continue
            if emb.ndim != 2:
                raise MetricInputError(f"{name} embeddings must be (N, E), got {tuple(emb.shape)}")
            getattr(self, name).append(emb.detach().double())

    def compute(self) -> torch.Tensor:
        real, generated = dim_zero_cat(self.real), dim_zero_cat(self.generated)
        if real.shape[0] < 2 or generated.shape[0] < 2:
            raise MetricInputError(
                f"FID needs at least 2 embeddings per set, got {real.shape[0]} real and {generated.shape[0]} generated"
            )
        return torch.tensor(frechet_distance(real.cpu().numpy(), generated.cpu().numpy()), dtype=torch.float32)


def _two_draws(population: int, count: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Two independent seeded draws of `count` distinct indices out of `population`."""
    gen = torch.Generator().manual_seed(seed)
    return torch.randperm(population, generator=gen)[:count], torch.randperm(population, generator=gen)[:count]


class Diversity(Metric):
    """Mean distance between `num_pairs` random pairs of embeddings (two seeded draws without replacement)."""

    full_state_update = False

    def __init__(self, num_pairs: int = 300, seed: int = 0, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.num_pairs, self.seed = num_pairs, seed
        self.add_state("embeddings", [], dist_reduce_fx="cat")
        self.add_state("index", [], dist_reduce_fx="cat")

    def update(self, embeddings: torch.Tensor, index: torch.Tensor | None = None) -> None:
        if embeddings.ndim != 2:
            raise MetricInputError(f"embeddings must be (N, E), got {tuple(embeddings.shape)}")
        self.embeddings.append(embeddings.detach().double())
        self.index.append(index_rows(index, embeddings.shape[0], embeddings.device))

    def compute(self) -> torch.Tensor:
        (emb,) = sort_by_index(dim_zero_cat(self.index), dim_zero_cat(self.embeddings))
        if emb.shape[0] < self.num_pairs:
            raise MetricInputError(f"Diversity draws {self.num_pairs} distinct samples but got only {emb.shape[0]}")
        first, second = _two_draws(emb.shape[0], self.num_pairs, self.seed)
        return torch.linalg.vector_norm(emb[first] - emb[second], dim=-1).mean().float()


class MultiModality(Metric):
    """Mean distance of `num_pairs` random pairs among the generations of each caption.

    update() takes (C, R, E): R generations for each of C captions (the protocol uses C = 100,
    R = 30). The same seeded pair draw is used for every caption.
    """

    full_state_update = False

    def __init__(self, num_pairs: int = 10, seed: int = 0, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.num_pairs, self.seed = num_pairs, seed
        self.add_state("embeddings", [], dist_reduce_fx="cat")
        self.add_state("index", [], dist_reduce_fx="cat")

    def update(self, embeddings: torch.Tensor, index: torch.Tensor | None = None) -> None:
        if embeddings.ndim != 3:
            raise MetricInputError(f"embeddings must be (captions, generations, E), got {tuple(embeddings.shape)}")
        self.embeddings.append(embeddings.detach().double())
        self.index.append(index_rows(index, embeddings.shape[0], embeddings.device))

    def compute(self) -> torch.Tensor:
        (emb,) = sort_by_index(dim_zero_cat(self.index), dim_zero_cat(self.embeddings))
        if emb.shape[0] == 0:
            raise MetricInputError("MultiModality has no captions")
        if emb.shape[1] < self.num_pairs:
            raise MetricInputError(
                f"MultiModality draws {self.num_pairs} distinct generations but each caption has {emb.shape[1]}"
            )
        first, second = _two_draws(emb.shape[1], self.num_pairs, self.seed)
        return torch.linalg.vector_norm(emb[:, first] - emb[:, second], dim=-1).mean().float()
