"""Motion completion errors over the generated frames: ADE (all frames) and FDE (last frame).

The error of one frame is, by default, the L2 norm of the whole flattened pose difference
(J x 3 values), as the official MotionGPT evaluation computes it and as the paper's Table 5
reports it. `per_joint=True` gives the mean of the J joint distances instead (about sqrt(J)
times smaller: ~4.7x for 22 joints); its values are not comparable with the paper's and are
labelled "per joint" wherever the protocol prints them.
"""

from __future__ import annotations

import torch
from torchmetrics import Metric

from mgpt.eval.metrics.ordering import MetricInputError


def _check_joints(pred: torch.Tensor, target: torch.Tensor) -> None:
    if pred.shape != target.shape or pred.ndim != 4 or pred.shape[-1] != 3:
        raise MetricInputError(
            f"expected matching (B, T, J, 3) joints, got {tuple(pred.shape)} and {tuple(target.shape)}"
        )


def frame_errors(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, T, J, 3) joint positions -> (B, T) mean L2 error over joints."""
    _check_joints(pred, target)
    return torch.linalg.vector_norm(pred.double() - target.double(), dim=-1).mean(-1)


def pose_errors(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, T, J, 3) joint positions -> (B, T) L2 norm of each frame's flattened pose difference."""
    _check_joints(pred, target)
    return torch.linalg.vector_norm((pred.double() - target.double()).flatten(2), dim=-1)


def valid_lengths(lengths: torch.Tensor | None, batch: int, frames: int, minimum: int = 1) -> torch.Tensor:
    """Per-sample valid frame counts (all frames when None), checked against the padded length."""
    if lengths is None:
        if batch and frames < minimum:
            raise MetricInputError(f"need at least {minimum} frames per sample, got {frames}")
        return torch.full((batch,), frames, dtype=torch.long)
    lengths = torch.as_tensor(lengths, dtype=torch.long).reshape(-1).cpu()
    if lengths.numel() != batch or (batch and (int(lengths.min()) < minimum or int(lengths.max()) > frames)):
        raise MetricInputError(f"lengths must be {batch} values in [{minimum}, {frames}], got {lengths.tolist()}")
    return lengths


class RunningMean(Metric):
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


class _DisplacementError(RunningMean):
    """Per-frame errors of the flattened pose (default) or, with per_joint, the mean joint error."""

    def __init__(self, per_joint: bool = False, scale: float = 1.0, **kwargs: object) -> None:
        super().__init__(scale=scale, **kwargs)
        self.per_joint = per_joint

    def _errors(
        self, pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        err = frame_errors(pred, target) if self.per_joint else pose_errors(pred, target)
        return err, valid_lengths(lengths, err.shape[0], err.shape[1]).to(err.device)


class AverageDisplacementError(_DisplacementError):
    """ADE: per sample, the mean over its valid frames of the frame error; averaged over samples.

    update(pred, target, lengths): only the frames the model generated, (B, T, J, 3), with the
    number of valid (unpadded) frames per sample. Padded frames never count (the official code
    runs its frame slices to the end of the padded batch).
    """

    def update(self, pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor | None = None) -> None:
        err, lengths = self._errors(pred, target, lengths)
        mask = torch.arange(err.shape[1], device=err.device) < lengths.unsqueeze(1)
        self.total += ((err * mask).sum(1) / lengths).sum()
        self.count += err.shape[0]


class FinalDisplacementError(_DisplacementError):
    """FDE: the frame error at each sample's last valid frame, averaged over samples."""

    def update(self, pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor | None = None) -> None:
        err, lengths = self._errors(pred, target, lengths)
        self.total += err.gather(1, (lengths - 1).unsqueeze(1)).sum()
        self.count += err.shape[0]
