"""The T5 architectures mgpt builds, by name, and their parameter counts.

Two families, each in three sizes:

- `t5-small|base|large`: T5 v1.0 (ReLU feed-forward, output layer tied to the embeddings), the
  dimensions the MotionGPT paper gives for its 60M / 220M / 770M models. Folders of the original
  T5 checkpoints load into them.
- `flan-t5-small|base|large`: the T5 v1.1 architecture of the Flan-T5 checkpoints the paper starts
  from (gated-GELU feed-forward, untied output layer, Flan-T5's published widths and depths).
  `model.lm.pretrained` folders of Flan-T5 load into these.

`tiny` and `flan-t5-tiny` are CPU test sizes of the two families; they are the only presets an
LM stage trains from random weights without being told to (`model.lm.pretrained=none`).

    python -m mgpt.lm.presets     # the parameter table of the README, computed from the configs
"""

from __future__ import annotations

from dataclasses import dataclass

from transformers import T5Config

from mgpt.lm.config import LMConfig

# T5's SentencePiece vocabulary has 32,100 ids (32,000 pieces + 100 sentinels); its checkpoints
# pad the embedding to 32,128 rows. Published parameter counts use the padded size.
T5_TEXT_VOCAB = 32100
T5_EMBEDDING_ROWS = 32128


@dataclass(frozen=True)
class T5Preset:
    d_model: int
    d_ff: int
    d_kv: int
    num_layers: int  # encoder layers
    num_decoder_layers: int
    num_heads: int
    # "relu" is T5 v1.0; "gated-gelu" is T5 v1.1 / Flan-T5.
    feed_forward_proj: str = "relu"
    tie_word_embeddings: bool = True
    # A CPU test size: trained from random weights without an explicit model.lm.pretrained=none.
    test_size: bool = False


_V1_1 = {"feed_forward_proj": "gated-gelu", "tie_word_embeddings": False}

PRESETS: dict[str, T5Preset] = {
    "tiny": T5Preset(64, 128, 16, 2, 2, 4, test_size=True),
    "t5-small": T5Preset(512, 2048, 64, 6, 6, 8),
    "t5-base": T5Preset(768, 3072, 64, 12, 12, 12),
    "t5-large": T5Preset(1024, 4096, 64, 24, 24, 16),
    "flan-t5-tiny": T5Preset(64, 96, 16, 2, 2, 4, **_V1_1, test_size=True),
    "flan-t5-small": T5Preset(512, 1024, 64, 8, 8, 6, **_V1_1),
    "flan-t5-base": T5Preset(768, 2048, 64, 12, 12, 12, **_V1_1),
    "flan-t5-large": T5Preset(1024, 2816, 64, 24, 24, 16, **_V1_1),
}


class LMBuildError(ValueError):
    """Unknown preset, unsupported precision, or a pretrained folder that cannot be used."""


# The architecture fields of a transformers T5Config that a preset fixes (a pretrained folder
# must agree on all of them to load into the preset).
ARCHITECTURE_FIELDS = (
    "d_model",
    "d_ff",
    "d_kv",
    "num_layers",
    "num_decoder_layers",
    "num_heads",
    "feed_forward_proj",
    "tie_word_embeddings",
)


def preset_config(preset: str, vocab_size: int, cfg: LMConfig | None = None) -> T5Config:
    """The T5Config of a preset for a vocabulary of `vocab_size` ids (pad 0, eos 1 as in T5).

    transformers 5 turns `tie_word_embeddings=False` into `scale_decoder_outputs=False` and ties
    T5's output layer anyway; `mgpt.lm.model.new_model` unties it for the v1.1 presets.
    """
    p = get_preset(preset)
    return T5Config(
        vocab_size=vocab_size,
        **{name: getattr(p, name) for name in ARCHITECTURE_FIELDS},
        dropout_rate=(cfg or LMConfig()).dropout_rate,
        pad_token_id=0,
        eos_token_id=1,
        decoder_start_token_id=0,
    )


def get_preset(name: str) -> T5Preset:
    if name not in PRESETS:
        raise LMBuildError(f"unknown LM preset {name!r}; known: {', '.join(PRESETS)}")
    return PRESETS[name]


def count_parameters(preset: str, vocab_size: int) -> int:
    """Parameters of the preset's model for `vocab_size` ids, from its dimensions alone (lets the
    770M presets be counted without allocating them)."""
    p = get_preset(preset)
    d, ff, inner = p.d_model, p.d_ff, p.num_heads * p.d_kv
    attention = 4 * d * inner  # q, k, v, o without biases
    ffn = (3 if p.feed_forward_proj.startswith("gated-") else 2) * d * ff
    # Relative position buckets, in the first layer of each stack (T5Config's default 32 buckets).
    rel_bias = T5Config().relative_attention_num_buckets * p.num_heads
    encoder = p.num_layers * (attention + ffn + 2 * d) + rel_bias + d  # + layer norms
    decoder = p.num_decoder_layers * (2 * attention + ffn + 3 * d) + rel_bias + d
    embeddings = vocab_size * d
    lm_head = 0 if p.tie_word_embeddings else vocab_size * d
    return encoder + decoder + embeddings + lm_head


def parameter_table(motion_rows: int) -> list[tuple[str, str, int, int]]:
    """(preset, family, parameters with T5's 32,128 embedding rows, parameters with the motion
    vocabulary: T5's 32,100 text ids + `motion_rows`), for every paper-size preset."""
    rows = []
    for name, preset in PRESETS.items():
        if preset.test_size:
            continue
        family = "T5 v1.1 (Flan-T5)" if preset.feed_forward_proj == "gated-gelu" else "T5 v1.0"
        backbone = count_parameters(name, T5_EMBEDDING_ROWS)
        extended = count_parameters(name, T5_TEXT_VOCAB + motion_rows)
        rows.append((name, family, backbone, extended))
    return rows


def main() -> None:
    # K = 512 codes + <motion_start>, <motion_end>, <motion_mask>.
    motion_rows = 512 + 3
    print(
        "| preset | family | d_model | d_ff | layers (enc+dec) | heads | parameters (32,128 rows) "
        f"| parameters with the motion vocabulary ({T5_TEXT_VOCAB + motion_rows:,} rows) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, family, backbone, extended in parameter_table(motion_rows):
        p = PRESETS[name]
        print(
            f"| `{name}` | {family} | {p.d_model} | {p.d_ff} | {p.num_layers}+{p.num_decoder_layers} "
            f"| {p.num_heads} | {backbone / 1e6:.1f}M | {extended / 1e6:.1f}M |"
        )


if __name__ == "__main__":
    main()
