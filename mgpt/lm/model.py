"""The T5 motion-language model: built from a preset (mgpt/lm/presets.py) or loaded from a
pretrained folder of the preset's architecture and grown to the motion vocabulary.

Growing a pretrained model: the tokenizer keeps every text id and the motion tokens are appended
(mgpt/lm/vocab.py), so rows [0, text ids) of the embedding and of the output layer stay as they
are and every row from the first motion id on is new (Flan-T5's 28 padding rows past its 32,100
text ids included). New rows are set, not sampled:

- output layer: exactly the mean of the text rows. A new token's logit is then the average of
  the text logits, which can never exceed the best of them, so the extended model answers a
  text-only prompt with the same greedy tokens as the model it was built from; training moves
  the rows apart (each motion token is the target at different positions).
- input embedding: the mean of the text rows plus Gaussian noise of a tenth of their per-dimension
  spread (seeded), so motion codes enter the encoder distinguishable from the first step. When the
  output layer is tied to the embedding (T5 v1.0) the rows are the exact mean, for the reason above.

Precision: T5 is trained and run in bf16 or fp32 only. In fp16 its feed-forward activations
overflow (inf, then NaN losses); `check_precision` refuses the fp16 settings of Lightning.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torch import nn
from transformers import T5ForConditionalGeneration
from transformers.models.t5.modeling_t5 import T5Attention

from mgpt.lm.config import LMConfig, pretrained_folder
from mgpt.lm.presets import ARCHITECTURE_FIELDS, PRESETS, LMBuildError, get_preset, preset_config
from mgpt.lm.vocab import MotionVocab

_FP16 = {"16", "16-mixed", "16-true", "fp16", "float16", "half"}
# Spread of the noise on new input-embedding rows, relative to the text rows' spread.
NEW_ROW_NOISE = 0.1


def check_precision(precision: str | int) -> None:
    """Raise LMBuildError for fp16 settings; T5 needs bf16 ("bf16-mixed", "bf16-true") or fp32."""
    if str(precision).lower() in _FP16:
        raise LMBuildError(
            f"precision {precision!r}: T5 overflows in float16; use 'bf16-mixed', 'bf16-true' or '32-true'"
        )


def check_start(cfg: LMConfig) -> dict[str, str]:
    """How an LM stage starts, for run.json: {"lm_start": "pretrained", "folder": ...} or
    {"lm_start": "random"}. A paper-size preset with no pretrained folder is refused unless
    random weights are asked for explicitly (model.lm.pretrained=none)."""
    if cfg.preset not in PRESETS:
        raise LMBuildError(f"unknown LM preset {cfg.preset!r}; known: {', '.join(PRESETS)}")
    folder = pretrained_folder(cfg)
    if folder is not None:
        return {"lm_start": "pretrained", "folder": str(Path(folder).resolve())}
    if cfg.pretrained is None and not PRESETS[cfg.preset].test_size:
        raise LMBuildError(
            f"model.lm.preset={cfg.preset} starts from pretrained weights: pass model.lm.pretrained=/path/to/"
            f"{cfg.preset} (a local folder of that checkpoint), or model.lm.pretrained=none to train from random weights"
        )
    return {"lm_start": "random"}


def build_model(cfg: LMConfig, vocab: MotionVocab) -> T5ForConditionalGeneration:
    """A fresh model of `cfg.preset`, or the pretrained folder grown to the motion vocabulary."""
    folder = pretrained_folder(cfg)
    model = new_model(cfg.preset, len(vocab), cfg) if folder is None else load_pretrained(folder, vocab, cfg.preset)
    set_dropout(model, cfg.dropout_rate, cfg.attention_dropout_rate)
    return model


def set_dropout(model: T5ForConditionalGeneration, rate: float, attention_rate: float | None = None) -> None:
    """Set both of T5's dropouts: the nn.Dropout modules on hidden states (`rate`) and the float
    each attention layer copies from its config when built (`attention_rate`, None = `rate`).

    Changing the config after construction reaches neither, and the module loop alone would leave
    a checkpoint's attention dropout in place (Flan-T5's 0.1 under model.lm.dropout_rate=0).
    """
    attention_rate = rate if attention_rate is None else attention_rate
    for name, value in (("dropout_rate", rate), ("attention_dropout_rate", attention_rate)):
        if not 0.0 <= value < 1.0:
            raise LMBuildError(f"model.lm.{name} must be in [0, 1), got {value}")
    model.config.dropout_rate = rate
    for module in model.modules():
        if isinstance(module, nn.Dropout):
            module.p = rate
        elif isinstance(module, T5Attention):
            module.dropout = attention_rate


def new_model(preset: str, vocab_size: int, cfg: LMConfig | None = None) -> T5ForConditionalGeneration:
    """A randomly initialised model of the preset (output layer untied for the v1.1 presets)."""
    model = T5ForConditionalGeneration(preset_config(preset, vocab_size, cfg))
    if not get_preset(preset).tie_word_embeddings:
        untie_output_layer(model, fresh=True)
    return model


def untie_output_layer(model: T5ForConditionalGeneration, fresh: bool = False) -> None:
    """Keep T5's output layer apart from its embedding (T5 v1.1 / Flan-T5).

    transformers 5 forces T5Config.tie_word_embeddings to True and ties lm_head to the shared
    embedding on every tie_weights() (resize_token_embeddings calls it): loading Flan-T5 keeps its
    own output layer only because the checkpoint's values differ, and the next resize would
    overwrite it. The model's own tying map loses its lm_head entry here, so the encoder and
    decoder embeddings stay tied to `shared` and the output layer stays separate (a copy of the
    values it had). `fresh`: a just-built model, whose output layer gets T5's own initialisation
    (normal, std initializer_factor) instead.
    """
    mapping = dict(type(model)._tied_weights_keys or {})
    mapping.pop("lm_head.weight", None)
    model._tied_weights_keys = mapping
    model.all_tied_weights_keys = model.get_expanded_tied_weights_keys(all_submodels=True)
    head = model.get_output_embeddings()
    if head.weight is model.get_input_embeddings().weight:
        head.weight = nn.Parameter(head.weight.detach().clone())
    if fresh:
        with torch.no_grad():
            head.weight.normal_(0.0, model.config.initializer_factor)


def _folder_architecture(folder: Path) -> dict[str, Any]:
    """The architecture fields of a model folder's config.json as written (before transformers
    reinterprets tie_word_embeddings), with T5Config's defaults for absent ones."""
    path = folder / "config.json"
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise LMBuildError(f"cannot read the model config {path}: {err}") from err
    defaults = {"num_decoder_layers": raw.get("num_layers"), "feed_forward_proj": "relu", "tie_word_embeddings": True}
    found = {name: raw.get(name, defaults.get(name)) for name in ARCHITECTURE_FIELDS}
    # A v1.1 model written by transformers 5 says tie_word_embeddings=true (it forces that) and
    # keeps the untied layout as scale_decoder_outputs=false.
    found["tie_word_embeddings"] = (
        bool(found["tie_word_embeddings"]) and raw.get("scale_decoder_outputs", True) is not False
    )
    return found


def check_architecture(folder: Path, preset: str) -> None:
    """Refuse a pretrained folder whose architecture is not the preset's (one line naming the fields)."""
    found = _folder_architecture(folder)
    expected = get_preset(preset)
    wrong = [
        f"{name}={found[name]} (preset: {getattr(expected, name)})"
        for name in ARCHITECTURE_FIELDS
        if found[name] != getattr(expected, name)
    ]
    if wrong:
        raise LMBuildError(
            f"model.lm.pretrained={folder} is not a {preset} model: {', '.join(wrong)}; choose the "
            "model/lm preset of that checkpoint"
        )


def load_pretrained(
    pretrained: str | Path, vocab: MotionVocab, preset: str, seed: int = 0
) -> T5ForConditionalGeneration:
    """A pretrained T5 / Flan-T5 of `preset`'s architecture whose embedding and output rows are
    grown to `vocab` (new rows as the module docstring says), with the checkpoint's own dropout
    (build_model then sets model.lm's, for both starts alike)."""
    folder = Path(pretrained)
    if not (folder / "config.json").is_file():
        raise LMBuildError(
            f"model.lm.pretrained={pretrained}: no config.json there (a local folder written by "
            "save_pretrained is needed, e.g. a download of google/flan-t5-base)"
        )
    check_architecture(folder, preset)
    try:
        model = T5ForConditionalGeneration.from_pretrained(str(folder))
    except (OSError, ValueError) as err:
        raise LMBuildError(f"cannot load a T5 model from {pretrained!r}: {' '.join(str(err).split())}") from err
    if not get_preset(preset).tie_word_embeddings:
        untie_output_layer(model)
    text_ids = vocab.motion_offset  # every id below the first motion code is the pretrained tokenizer's own
    if model.config.vocab_size < text_ids:
        raise LMBuildError(
            f"{pretrained}: the model has {model.config.vocab_size} embedding rows for a tokenizer "
            f"of {text_ids} ids; the tokenizer is not this model's"
        )
    model.resize_token_embeddings(len(vocab), mean_resizing=False)
    init_new_rows(model, text_ids, seed)
    # from_pretrained returns eval mode, and Lightning keeps a submodule's mode: train like a fresh model.
    return model.train()


@torch.no_grad()
def init_new_rows(model: T5ForConditionalGeneration, text_ids: int, seed: int = 0) -> None:
    """Set every embedding / output row from `text_ids` on (see the module docstring)."""
    embedding = model.get_input_embeddings().weight
    text = embedding[:text_ids].float()
    mean = text.mean(0)
    new = embedding.shape[0] - text_ids
    rows = mean.expand(new, -1).clone()
    head = model.get_output_embeddings().weight
    tied = head is embedding
    if not tied:
        generator = torch.Generator().manual_seed(seed)
        noise = torch.randn(new, text.shape[1], generator=generator)
        rows += noise * text.std(0) * NEW_ROW_NOISE
    embedding[text_ids:] = rows.to(embedding.dtype)
    if not tied:
        head[text_ids:] = head[:text_ids].float().mean(0).to(head.dtype)
