"""Motion-language model (T5) settings. Presets in conf/model/lm/ only change these values."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class LMConfig:
    preset: str = "base"
    # Local folder of a pretrained T5 / Flan-T5 (or a hub name where one is reachable); None =
    # build from the preset and train a SentencePiece vocabulary on the captions.
    pretrained: str | None = None
    text_vocab_size: int = 2000
    max_source_len: int = 256
    max_target_len: int = 256
