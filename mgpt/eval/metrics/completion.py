"""Motion completion errors over the generated frames: ADE (all frames) and FDE (last frame)."""

from __future__ import annotations

import torch
from torchmetrics import Metric

from mgpt.eval.metrics._ordering import MetricInputError


def frame_errors(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, T, J, 3) joint positions -> (B, T) mean L2 error over joints."""
    if pred.shape != target.shape or pred.ndim != 4 or pred.shape[-1] != 3:
        raise MetricInputError(f"expected matching (B, T, J, 3) joints, got {tuple(pred.shape)} and {tuple(target.shape)}")
    return torch.linalg.vector_norm(pred.double() - target.double(), dim=-1).mean(-1)


def valid_lengths(lengths: torch.Tensor | None, batch: int, frames: int, minimum: int = 1) -> torch.Tensor:
    """Per-sample valid frame counts (all frames when None), checked against the padded length."""
    if lengths is None:
        return torch.full((batch,), frames, dtype=torch.long)
    lengths = torch.as_tensor(lengths, dtype=torch.long).reshape(-1).cpu()
    if lengths.numel() != batch or int(lengths.min()) < minimum or int(lengths.max()) > frames:
        raise MetricInputError(f"lengths must be {batch} values in [{minimum}, {frames}], got {lengths.tolist()}")
    return lengths


class _RunningMean(Metric):
    """A sum and a count (DDP reduces both by summing); subclasses decide what one count is."""

    full_state_update = False
    higher_is_better = False

    def __init__(self, scale: float = 1.0, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.scale = scale  # e.g. 1000 for joints in metres reported in millimetres
        self.add_state("total", torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def compute(self) -> torch.Tensor:
        if int(self.count) == 0:
            raise MetricInputError(f"{type(self).__name__} has no samples")
        return (self.total / self.count * self.scale).float()


class AverageDisplacementError(_RunningMean):
    """ADE: per sample, the mean over valid frames and joints of the L2 error; averaged over samples.

    update(pred, target, lengths): only the frames the model generated, (B, T, J, 3), with the
    number of valid (unpadded) frames per sample.
    """

    def update(self, pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor | None = None) -> None:
        err = frame_errors(pred, target)
        lengths = valid_lengths(lengths, err.shape[0], err.shape[1]).to(err.device)
        mask = torch.arange(err.shape[1], device=err.device) < lengths.unsqueeze(1)
        self.total += ((err * mask).sum(1) / lengths).sum()
        self.count += err.shape[0]


class FinalDisplacementError(_RunningMean):
    """FDE: the mean joint L2 error at each sample's last valid frame, averaged over samples."""

    def update(self, pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor | None = None) -> None:
        err = frame_errors(pred, target)
        lengths = valid_lengths(lengths, err.shape[0], err.shape[1]).to(err.device)
        self.total += err.gather(1, (lengths - 1).unsqueeze(1)).sum()
        self.count += err.shape[0]
