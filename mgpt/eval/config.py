"""Text-motion evaluator settings (Guo et al. architecture)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class EvaluatorConfig:
    preset: str = "base"
    embed_dim: int = 512
    # File of word vectors (.npy rows + word list) or None to learn word embeddings.
    word_vectors: str | None = None
    max_words: int = 20
