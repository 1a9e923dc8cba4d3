"""Motion-language model (T5) settings. Presets in mgpt/conf/model/lm/ only change these values.

Precision: T5 overflows in float16 (activations of the feed-forward blocks exceed 65504 and turn
into inf/NaN, a known property of the architecture), so train and run it in bf16 or fp32 only;
`mgpt.lm.model.check_precision` refuses fp16 settings.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path

from mgpt.motion.skeleton import HUMANML3D
from mgpt.vq.config import VQConfig

# model.lm.pretrained value that asks for random weights explicitly.
RANDOM_INIT = "none"
FRAMES_PER_CODE = VQConfig().frames_per_code  # the default tokenizer's temporal downsampling


@dataclass
class SpanCorruptionConfig:
    # T5's defaults: 15% of the tokens are dropped, in spans of mean length 3.
    noise_density: float = 0.15
    mean_span_length: float = 3.0


class DecodingMode(StrEnum):
    # Lower-case names: OmegaConf reads an enum field from YAML by member name.
    greedy = "greedy"
    sample = "sample"
    beam = "beam"


@dataclass
class TaskDecoding:
    """How the answers of one task are decoded."""

    mode: DecodingMode = DecodingMode.greedy
    temperature: float = 1.0
    top_k: int = 0  # 0 = no top-k filtering
    top_p: float = 1.0  # 1.0 = no nucleus filtering
    num_beams: int = 4


# The fields of TaskDecoding that a DecodingConfig can override for every task of a call.
TASK_DECODING_FIELDS = ("mode", "temperature", "top_k", "top_p", "num_beams")


# The instruction templates (task names and answer kinds are read from here, not restated).
TEMPLATES_FILE = Path(__file__).resolve().parent / "templates" / "templates.json"


def paper_decoding(answer: str) -> TaskDecoding:
    """How the paper decodes an answer kind: motions sampled, text greedy. The official code calls
    transformers' generate() with do_sample=True and nothing else for motions, i.e. generate's
    defaults: top-k 50 at temperature 1."""
    return TaskDecoding(mode=DecodingMode.sample, top_k=50) if answer == "motion" else TaskDecoding()


def _paper_task_decoding() -> dict[str, TaskDecoding]:
    tasks = json.loads(TEMPLATES_FILE.read_text(encoding="utf-8"))["tasks"]
    return {task: paper_decoding(spec["answer"]) for task, spec in tasks.items()}


@dataclass
class DecodingConfig:
    # Every task's own settings, by default as the paper and its code decode: motion answers
    # (text-to-motion family, prediction, in-between) sampled, text answers (captions, lengths)
    # greedy. Change one with e.g. model.lm.decoding.tasks.m2t.mode=beam.
    tasks: dict[str, TaskDecoding] = field(default_factory=_paper_task_decoding)
    # Overrides for every task of a call (None: each task's own value); what `mgpt generate
    # --greedy / --temperature ...` sets.
    mode: DecodingMode | None = None
    temperature: float | None = None
    top_k: int | None = None
    top_p: float | None = None
    num_beams: int | None = None
    # Upper bound on generated tokens for an answer without a requested length.
    max_new_tokens: int = 200
    # Bounds on motion codes without a requested duration: the longest training motion, 196 / 4 = 49.
    min_motion_codes: int = 1
    max_motion_codes: int = HUMANML3D.max_frames // FRAMES_PER_CODE
    # A requested duration allows codes in [codes of the duration - slack, ... + slack].
    length_slack_codes: int = 0
    seed: int | None = None

    def for_task(self, task: str, answer: str) -> TaskDecoding:
        """The settings `task` is decoded with; `answer` ("motion" | "text") is its answer kind."""
        own = self.tasks.get(task) or paper_decoding(answer)  # a prompt of no template task (`ask`)
        overrides = {name: getattr(self, name) for name in TASK_DECODING_FIELDS if getattr(self, name) is not None}
        return replace(own, **overrides)


@dataclass
class CompletionConfig:
    """How the motion-completion tasks split a motion into what is shown and what is answered."""

    # Prediction shows the first `prediction_given` of the codes and answers the rest, in training
    # and at generation (the paper conditions on the first 20 %).
    prediction_given: float = 0.2
    # In-between training masks one span at a random place, of a length drawn uniformly from
    # inbetween_masked +- inbetween_masked_spread of the codes (the paper masks "about 50 %
    # randomly"); at least one code stays on each side.
    inbetween_masked: float = 0.5
    inbetween_masked_spread: float = 0.1
    # In-between evaluation and generation keep the first and last `inbetween_kept` and ask for
    # the middle (the setting the paper evaluates with: 25 % at each end).
    inbetween_kept: float = 0.25


@dataclass
class LMConfig:
    # Architecture preset (mgpt/lm/presets.py): tiny | flan-t5-tiny (CPU tests), t5-small|base|large
    # (T5 v1.0), flan-t5-small|base|large (T5 v1.1, what Flan-T5 folders load into).
    preset: str = "flan-t5-base"
    # Local folder of a pretrained T5 / Flan-T5 of the preset's architecture, extended with the
    # motion tokens (the paper's start); "none" = random weights and a SentencePiece vocabulary
    # trained on the captions. Unset (None) is allowed for the CPU test presets only.
    pretrained: str | None = None
    text_vocab_size: int = 2000
    # Sentinels <extra_id_N> for span corruption (T5 ships 100; a pretrained tokenizer's own are used).
    num_sentinels: int = 100
    max_source_len: int = 256
    max_target_len: int = 256
    dropout_rate: float = 0.1
    # Dropout on the attention probabilities; None = dropout_rate (T5's own single setting). On
    # CPU it is most of dropout's cost (the tiny preset's instruction stage: 1.6x slower with both
    # at 0.1, 1.3x with the hidden-state dropout alone), so small runs may keep it at 0.
    attention_dropout_rate: float | None = None
    # Motion frames per code (the VQ-VAE's temporal downsampling) and the motion frame rate.
    frames_per_code: int = FRAMES_PER_CODE
    fps: float = HUMANML3D.fps
    span_corruption: SpanCorruptionConfig = field(default_factory=SpanCorruptionConfig)
    decoding: DecodingConfig = field(default_factory=DecodingConfig)
    completion: CompletionConfig = field(default_factory=CompletionConfig)


def pretrained_folder(cfg: LMConfig) -> str | None:
    """The folder to start from, or None for random weights (pretrained unset or "none")."""
    return None if cfg.pretrained in (None, RANDOM_INIT) else cfg.pretrained
