"""Tiny vocabulary and model shared by the LM tests (built in a second, no files needed)."""

from __future__ import annotations

import torch

from mgpt.lm.config import LMConfig
from mgpt.lm.model import build_model
from mgpt.lm.templates import load_templates
from mgpt.lm.vocab import MotionVocab

CAPTIONS = [
    "a man walks forward and then turns left.",
    "a person jumps up twice with both feet",
    "someone waves with the right hand",
    "the person crouches down and stands back up",
    "a figure runs in a circle counterclockwise",
]
CODEBOOK = 24


def template_texts() -> list[str]:
    return [t.input for split in ("train", "heldout") for ts in load_templates(split).values() for t in ts]


def tiny_vocab(codebook_size: int = CODEBOOK) -> MotionVocab:
    return MotionVocab.train(CAPTIONS + template_texts(), codebook_size=codebook_size, text_vocab_size=400)


def tiny_model(vocab: MotionVocab, seed: int = 0):
    torch.manual_seed(seed)
    return build_model(LMConfig(preset="tiny", dropout_rate=0.0), vocab).eval()
