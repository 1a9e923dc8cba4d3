"""Motion-language model (T5) settings. Presets in conf/model/lm/ only change these values.

Precision: T5 overflows in float16 (activations of the feed-forward blocks exceed 65504 and turn
into inf/NaN, a known property of the architecture), so train and run it in bf16 or fp32 only;
`mgpt.lm.model.check_precision` refuses fp16 settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class SpanCorruptionConfig:
    # T5's defaults: 15% of the tokens are dropped, in spans of mean length 3.
    noise_density: float = 0.15
    mean_span_length: float = 3.0


@dataclass
class DecodingConfig:
    # greedy | sample | beam
    mode: str = "greedy"
    temperature: float = 1.0
    top_k: int = 0  # 0 = no top-k filtering
    top_p: float = 1.0  # 1.0 = no nucleus filtering
    num_beams: int = 4
    # Upper bound on generated tokens for an answer without a requested length.
    max_new_tokens: int = 200
    # Bounds on motion codes when no duration is requested (196 frames / 4 = 49 codes).
    min_motion_codes: int = 1
    max_motion_codes: int = 50
    # A requested duration allows codes in [frames/4 - slack, frames/4 + slack].
    length_slack_codes: int = 0
    seed: int | None = None


@dataclass
class LMConfig:
    # tiny | small | base | large (architecture presets in mgpt/lm/model.py)
    preset: str = "base"
    # Local folder of a pretrained T5 / Flan-T5 (or a hub name where one is reachable); None =
    # build from the preset and train a SentencePiece vocabulary on the captions.
    pretrained: str | None = None
    text_vocab_size: int = 2000
    # Sentinels <extra_id_N> for span corruption (T5 ships 100).
    num_sentinels: int = 100
    max_source_len: int = 256
    max_target_len: int = 256
    dropout_rate: float = 0.1
    # "relu" is T5 v1.0 (the 60M / 220M / 770M sizes of the paper); Flan-T5 uses "gated-gelu".
    feed_forward_proj: str = "relu"
    tie_word_embeddings: bool = True
    # Motion frames per code (the VQ-VAE's temporal downsampling) and the motion frame rate.
    frames_per_code: int = 4
    fps: float = 20.0
    span_corruption: SpanCorruptionConfig = field(default_factory=SpanCorruptionConfig)
    decoding: DecodingConfig = field(default_factory=DecodingConfig)
