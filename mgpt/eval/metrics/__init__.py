"""Evaluation metrics as torchmetrics `Metric`s, correct under DDP (list states are gathered).

Order-dependent metrics (seeded shuffles and pair draws) accept a global sample `index` per
update and sort by it after gathering, so any number of ranks gives the single-process value.
"""

from mgpt.eval.metrics.bertscore import BERTScore
from mgpt.eval.metrics.captioning import CIDErD, RougeL, bleu_score, cider_d, normalize_caption, rouge_l
from mgpt.eval.metrics.code_usage import CodeUsage
from mgpt.eval.metrics.completion import AverageDisplacementError, FinalDisplacementError
from mgpt.eval.metrics.distribution import Diversity, FrechetDistance, MultiModality, frechet_distance
from mgpt.eval.metrics.ordering import MetricInputError
from mgpt.eval.metrics.reconstruction import MPJPE, PAMPJPE, AccelerationError, joints_scale_to_mm, procrustes_align
from mgpt.eval.metrics.retrieval import MultimodalDistance, RPrecision

__all__ = [
    "MPJPE",
    "PAMPJPE",
    "AccelerationError",
    "AverageDisplacementError",
    "BERTScore",
    "CIDErD",
    "CodeUsage",
    "Diversity",
    "FinalDisplacementError",
    "FrechetDistance",
    "MetricInputError",
    "MultiModality",
    "MultimodalDistance",
    "RPrecision",
    "RougeL",
    "bleu_score",
    "cider_d",
    "frechet_distance",
    "joints_scale_to_mm",
    "normalize_caption",
    "procrustes_align",
    "rouge_l",
]
