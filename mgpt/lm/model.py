"""The T5 motion-language model: built from a preset or loaded from a pretrained folder.

Precision: T5 is trained and run in bf16 or fp32 only. In fp16 its feed-forward activations
overflow (inf, then NaN losses); `check_precision` refuses the fp16 settings of Lightning.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from transformers import T5Config, T5ForConditionalGeneration

from mgpt.lm.config import LMConfig
from mgpt.lm.vocab import MotionVocab


class LMBuildError(ValueError):
    """Unknown preset, unsupported precision, or a pretrained folder that cannot be used."""


@dataclass(frozen=True)
class T5Preset:
    d_model: int
    d_ff: int
    d_kv: int
    num_layers: int  # encoder layers
    num_decoder_layers: int
    num_heads: int


# small / base / large are the T5 v1.0 sizes of the MotionGPT paper (60M / 220M / 770M with T5's
# 32k vocabulary); tiny is for CPU tests.
PRESETS: dict[str, T5Preset] = {
    "tiny": T5Preset(d_model=64, d_ff=128, d_kv=16, num_layers=2, num_decoder_layers=2, num_heads=4),
    "small": T5Preset(d_model=512, d_ff=2048, d_kv=64, num_layers=6, num_decoder_layers=6, num_heads=8),
    "base": T5Preset(d_model=768, d_ff=3072, d_kv=64, num_layers=12, num_decoder_layers=12, num_heads=12),
    "large": T5Preset(d_model=1024, d_ff=4096, d_kv=64, num_layers=24, num_decoder_layers=24, num_heads=16),
}

_FP16 = {"16", "16-mixed", "16-true", "fp16", "float16", "half"}


def check_precision(precision: str | int) -> None:
    """Raise LMBuildError for fp16 settings; T5 needs bf16 ("bf16-mixed", "bf16-true") or fp32."""
    if str(precision).lower() in _FP16:
        raise LMBuildError(
            f"precision {precision!r}: T5 overflows in float16; use 'bf16-mixed', 'bf16-true' or '32-true'"
        )


def preset_config(preset: str, vocab_size: int, cfg: LMConfig | None = None) -> T5Config:
    """The T5Config of a preset for a vocabulary of `vocab_size` ids (pad 0, eos 1 as in T5)."""
    if preset not in PRESETS:
        raise LMBuildError(f"unknown LM preset {preset!r}; known: {', '.join(PRESETS)}")
    cfg = cfg or LMConfig(preset=preset)
    p = PRESETS[preset]
    return T5Config(
        vocab_size=vocab_size,
        d_model=p.d_model,
        d_ff=p.d_ff,
        d_kv=p.d_kv,
        num_layers=p.num_layers,
        num_decoder_layers=p.num_decoder_layers,
        num_heads=p.num_heads,
        dropout_rate=cfg.dropout_rate,
        feed_forward_proj=cfg.feed_forward_proj,
        tie_word_embeddings=cfg.tie_word_embeddings,
        pad_token_id=0,
        eos_token_id=1,
        decoder_start_token_id=0,
    )


def count_parameters(config: T5Config) -> int:
    """Parameters of T5ForConditionalGeneration(config), computed from the config alone (lets the
    770M preset be checked without allocating it)."""
    d, ff, inner = config.d_model, config.d_ff, config.num_heads * config.d_kv
    gated = config.is_gated_act
    attention = 4 * d * inner  # q, k, v, o without biases
    ffn = (3 if gated else 2) * d * ff
    rel_bias = config.relative_attention_num_buckets * config.num_heads  # first layer of each stack
    encoder = config.num_layers * (attention + ffn + 2 * d) + rel_bias + d  # + layer norms
    decoder = config.num_decoder_layers * (2 * attention + ffn + 3 * d) + rel_bias + d
    embeddings = config.vocab_size * d
    lm_head = 0 if config.tie_word_embeddings else config.vocab_size * d
    return encoder + decoder + embeddings + lm_head


def build_model(cfg: LMConfig, vocab: MotionVocab) -> T5ForConditionalGeneration:
    """A fresh model of `cfg.preset`, or `cfg.pretrained` resized to the motion vocabulary."""
    if cfg.pretrained:
        return load_pretrained(cfg.pretrained, vocab)
    model = T5ForConditionalGeneration(preset_config(cfg.preset, len(vocab), cfg))
    return model


def load_pretrained(pretrained: str | Path, vocab: MotionVocab) -> T5ForConditionalGeneration:
    """A pretrained T5 / Flan-T5 whose embeddings are resized to `vocab` (new rows: the mean of
    the old ones, transformers' default)."""
    try:
        model = T5ForConditionalGeneration.from_pretrained(str(pretrained))
    except (OSError, ValueError) as err:
        raise LMBuildError(f"cannot load a T5 model from {pretrained!r}: {err}") from err
    if model.config.vocab_size != len(vocab):
        model.resize_token_embeddings(len(vocab))
    return model
