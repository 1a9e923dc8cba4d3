"""What an evaluation run computes (tasks, protocol, sizes), kept apart from the code that
computes it so that `mgpt-eval --help` and option checks load neither torch nor the data readers."""

from __future__ import annotations

from dataclasses import dataclass, field

from mgpt.eval.errors import ProtocolInputError
from mgpt.eval.protocols import PAPER, check_protocol
from mgpt.lm.config import CompletionConfig
from mgpt.motion.skeleton import HUMANML3D

GENERATION_TASKS = ("t2m", "m2t", "prediction", "inbetween")
TASKS = GENERATION_TASKS + ("reconstruction",)
LENGTH_MODES = ("gt", "predicted")


@dataclass
class ProtocolConfig:
    replications: int = 20
    seed: int = 0
    # "paper": the caption alone, sampled answers cut to the ground-truth length (the paper's
    # numbers); "length": the length below stated in the prompt (not comparable with the paper).
    protocol: str = PAPER
    # Under protocol "length" only: "gt" asks for the ground-truth length of each motion and
    # enforces it, "predicted" lets the model choose.
    length: str = "gt"
    tasks: list[str] = field(default_factory=lambda: list(GENERATION_TASKS))
    group_size: int = 32
    diversity_pairs: int = 300
    # MultiModality: captions x generations per caption, pairs drawn among each caption's generations.
    mm_captions: int = 100
    mm_generations: int = 30
    mm_pairs: int = 10
    prediction_keep: float = CompletionConfig.prediction_given
    inbetween_keep: float = CompletionConfig.inbetween_kept
    max_frames: int = HUMANML3D.max_frames
    show_progress: bool = True

    def validate(self, num_samples: int, with_evaluator: bool = True) -> None:
        unknown = sorted(set(self.tasks) - set(TASKS))
        if unknown or not self.tasks:
            raise ProtocolInputError(f"unknown or no tasks {unknown or self.tasks}; choose from {', '.join(TASKS)}")
        if self.length not in LENGTH_MODES:
            raise ProtocolInputError(f"length must be one of {LENGTH_MODES}, got {self.length!r}")
        check_protocol(self.protocol, self.length)
        if self.replications < 1:
            raise ProtocolInputError(f"replications must be >= 1, got {self.replications}")
        if not 0 < self.prediction_keep < 1 or not 0 < self.inbetween_keep < 0.5:
            raise ProtocolInputError("prediction_keep must be in (0, 1) and inbetween_keep in (0, 0.5)")
        needs = (
            {
                "R-Precision groups (group_size)": self.group_size,
                "Diversity pairs (diversity_pairs)": self.diversity_pairs,
            }
            if with_evaluator
            else {}
        )
        if "t2m" in self.tasks and self.mm_captions:
            needs["MultiModality captions (mm_captions)"] = self.mm_captions
        short = {k: v for k, v in needs.items() if v > num_samples}
        if short:
            wanted = ", ".join(f"{v} {k}" for k, v in short.items())
            raise ProtocolInputError(
                f"the split has {num_samples} captioned motions, fewer than the {wanted}; "
                "lower them or use a larger split"
            )
        if self.mm_captions and self.mm_generations < max(2, self.mm_pairs):
            raise ProtocolInputError(
                f"MultiModality draws {self.mm_pairs} distinct generations: mm_generations must be "
                f">= {max(2, self.mm_pairs)}, got {self.mm_generations}"
            )
