"""Instruction templates for every task of the protocol, stored as data (templates.json).

Each task has `train` phrasings and `heldout` phrasings that training never sees (the zero-shot
test). An entry is an input string (its output is the task's `output`) or {"input", "output"};
placeholders are {caption}, {motion}, {frames}, {seconds} and the range bounds {min_frames},
{max_frames}, {min_seconds}, {max_seconds}. Lengths are always the TRUE length of the motion:
frames at the motion's own frame rate, or seconds (the reference implementation stated motion
tokens at training time and frames at test time).

Length phrasings: an entry holding `{frame_count}` or `{duration}` stands for four templates, one
per kind of length request, which replace it by a length phrase of `LENGTH_PHRASES`: exact
("{frames} frames"), at most ("no more than {max_frames} frames"), at least and between. The
entries of a task take the synonyms of each kind in turn, so the set says "at most", "no more
than" and "up to" alike. Template ids list every exact (and literal) template first, then the
at-most, at-least and between ones.

What {motion} stands for depends on the task: the whole motion (t2m-like tasks, m2t), the first
20% of the codes in the input and the rest in the output (prediction), or the motion with a span
masked in the input and that span in the output (in-between: a random span of about half the
codes in training, the middle between the first and last 25 % at evaluation); see
`split_for_task` and mgpt.lm.config.CompletionConfig.
"""

from __future__ import annotations

import json
import math
import string
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np

from mgpt.lm.config import TEMPLATES_FILE, CompletionConfig, LMConfig
from mgpt.lm.vocab import MASKED_CODE, MotionVocab

SPLITS = ("train", "heldout")
FORMAT_VERSION = 2
PLACEHOLDERS = frozenset(
    {"caption", "motion", "frames", "seconds", "min_frames", "max_frames", "min_seconds", "max_seconds"}
)
# Kinds of length request, in template-id order.
LENGTH_KINDS = ("exact", "at_most", "at_least", "between")
# What the two length macros expand to, per kind; entry i of a task uses phrase i % len(...).
LENGTH_PHRASES: dict[str, dict[str, tuple[str, ...]]] = {
    "frame_count": {
        "exact": ("{frames} frames", "exactly {frames} frames"),
        "at_most": ("at most {max_frames} frames", "no more than {max_frames} frames", "up to {max_frames} frames"),
        "at_least": (
            "at least {min_frames} frames",
            "no fewer than {min_frames} frames",
            "a minimum of {min_frames} frames",
        ),
        "between": (
            "between {min_frames} and {max_frames} frames",
            "from {min_frames} to {max_frames} frames",
            "anywhere from {min_frames} to {max_frames} frames",
        ),
    },
    "duration": {
        "exact": ("{seconds} seconds", "exactly {seconds} seconds"),
        "at_most": (
            "at most {max_seconds} seconds",
            "no longer than {max_seconds} seconds",
            "up to {max_seconds} seconds",
        ),
        "at_least": (
            "at least {min_seconds} seconds",
            "no less than {min_seconds} seconds",
            "a minimum of {min_seconds} seconds",
        ),
        "between": (
            "between {min_seconds} and {max_seconds} seconds",
            "from {min_seconds} to {max_seconds} seconds",
            "anywhere from {min_seconds} to {max_seconds} seconds",
        ),
    },
}
# The protocol's defaults, for callers without a config (the evaluation protocol).
PREDICTION_GIVEN = CompletionConfig.prediction_given
INBETWEEN_KEPT = CompletionConfig.inbetween_kept


class TemplateError(ValueError):
    """Unknown task/template, malformed template data, or a sample that cannot fill a template."""


@dataclass
class TemplateSample:
    """What a template is filled from. `codes` are motion codes (0..K-1); num_frames is the true
    length of the motion in frames at `fps`; min_frames / max_frames (0: unset) are the bounds a
    range phrasing states (drawn around the true length when a template needs them and they are
    unset); frames_per_code is the tokenizer's downsampling."""

    caption: str = ""
    codes: Sequence[int] = ()
    num_frames: int = 0
    fps: float = LMConfig.fps
    min_frames: int = 0
    max_frames: int = 0
    frames_per_code: int = LMConfig.frames_per_code


@dataclass(frozen=True)
class Template:
    task: str
    template_id: int
    split: str
    input: str
    output: str

    @property
    def placeholders(self) -> frozenset[str]:
        return _fields(self.input) | _fields(self.output)

    @property
    def length_kind(self) -> str | None:
        """exact | at_most | at_least | between: the length request of the input; None without one."""
        return length_kind(_fields(self.input))


def length_kind(placeholders: frozenset[str]) -> str | None:
    low = bool(placeholders & {"min_frames", "min_seconds"})
    high = bool(placeholders & {"max_frames", "max_seconds"})
    if low and high:
        return "between"
    if low or high:
        return "at_least" if low else "at_most"
    return "exact" if placeholders & {"frames", "seconds"} else None


@lru_cache(maxsize=1024)
def _fields(text: str) -> frozenset[str]:
    """The placeholders of a template text (a few hundred texts, each parsed once)."""
    return frozenset(name for _, name, _, _ in string.Formatter().parse(text) if name is not None)


def _expand(entries: list[Any], default_output: str | None, where: str) -> list[tuple[str, str]]:
    """(input, output) pairs of a task's entries, length macros expanded (see the module docstring)."""
    pairs = []
    for entry in entries:
        pair = (entry, default_output) if isinstance(entry, str) else (entry.get("input"), entry.get("output"))
        if not isinstance(pair[0], str) or not isinstance(pair[1], str):
            raise TemplateError(f"{where}: entry {entry!r} needs an input and an output (or the task's output)")
        pairs.append(pair)
    expanded: list[tuple[str, str]] = []
    for kind in LENGTH_KINDS:
        macro_index = 0
        for source, target in pairs:
            macros = [m for m in LENGTH_PHRASES if "{" + m + "}" in source]
            if len(macros) > 1:
                raise TemplateError(f"{where}: {source!r} holds more than one length macro")
            if not macros:
                if kind == "exact":
                    expanded.append((source, target))
                continue
            macro = "{" + macros[0] + "}"
            phrase = _length_phrase(LENGTH_PHRASES[macros[0]][kind], macro_index, source.split(macro)[0])
            expanded.append((source.replace(macro, phrase), target))
            macro_index += 1
    return expanded


# After these words "from 3 to 5 seconds" reads badly ("a clip of from ..."), and after "of" so
# does "a minimum of"; such phrases are skipped there.
_PREPOSITIONS = frozenset({"of", "for", "over", "in", "during", "within", "into", "across", "with", "to", "by", "at"})


def _length_phrase(phrases: tuple[str, ...], index: int, before: str) -> str:
    """The index-th phrase in turn that reads well after `before` (the text up to the macro)."""
    words = before.lower().split()
    last = words[-1] if words else ""
    for k in range(len(phrases)):
        phrase = phrases[(index + k) % len(phrases)]
        if last in _PREPOSITIONS and phrase.split()[0] in ("from", "anywhere"):
            continue
        if last == "of" and phrase.startswith("a minimum of"):
            continue
        return phrase
    raise TemplateError(f"no length phrase reads well after {before!r}")


@lru_cache(maxsize=1)
def _load_data() -> dict[str, dict[str, Any]]:
    raw = TEMPLATES_FILE.read_text(encoding="utf-8")
    data = json.loads(raw)
    if data.get("format_version") != FORMAT_VERSION:
        raise TemplateError(f"templates.json format_version {data.get('format_version')} is not {FORMAT_VERSION}")
    tasks = {}
    for task, spec in data["tasks"].items():
        if spec.get("answer") not in ("motion", "text"):
            raise TemplateError(f"task {task}: answer must be 'motion' or 'text'")
        tasks[task] = {"answer": spec["answer"]}
        for split in SPLITS:
            pairs = _expand(spec[split], spec.get("output"), f"task {task} ({split})")
            for source, target in pairs:
                unknown = (_fields(source) | _fields(target)) - PLACEHOLDERS
                if unknown:
                    raise TemplateError(f"task {task}: unknown placeholder(s) {sorted(unknown)} in {source!r}")
            tasks[task][split] = pairs
    return tasks


def task_names() -> list[str]:
    return list(_load_data())


def answer_kind(task: str) -> str:
    """'motion' or 'text': what the model must answer for `task`."""
    return _task_spec(task)["answer"]


def _task_spec(task: str) -> dict[str, Any]:
    tasks = _load_data()
    if task not in tasks:
        raise TemplateError(f"unknown task {task!r}; known: {', '.join(tasks)}")
    return tasks[task]


def load_templates(split: str = "train") -> dict[str, list[Template]]:
    """Every task's templates of one split, by task name; template_id is the index in the list."""
    if split not in SPLITS:
        raise TemplateError(f"split must be one of {SPLITS}, got {split!r}")
    return {
        task: [Template(task, i, split, s, t) for i, (s, t) in enumerate(spec[split])]
        for task, spec in _load_data().items()
    }


def get_template(task: str, template_id: int, split: str = "train") -> Template:
    if split not in SPLITS:
        raise TemplateError(f"split must be one of {SPLITS}, got {split!r}")
    entries = _task_spec(task)[split]
    if not 0 <= template_id < len(entries):
        raise TemplateError(f"task {task} has {len(entries)} {split} templates; no template_id {template_id}")
    source, target = entries[template_id]
    return Template(task, template_id, split, source, target)


def template_ids(task: str, kind: str | None, split: str = "train") -> list[int]:
    """Ids of the templates of `task` whose input makes a length request of `kind` (None: none)."""
    return [t.template_id for t in load_templates(split)[task] if t.length_kind == kind]


def format_seconds(num_frames: int, fps: float, rounding: str = "nearest") -> str:
    """Seconds with one decimal, without a trailing '.0' ('4.5', '6'). rounding: nearest | up |
    down (bounds are rounded outwards, so a stated range always holds the frames it came from)."""
    seconds = num_frames / fps
    if rounding != "nearest":
        # round(.., 6) first: 0.3 * 10 is 3.0000000000000004 in floating point.
        seconds = {"up": math.ceil, "down": math.floor}[rounding](round(seconds * 10, 6)) / 10
    text = f"{seconds:.1f}"
    return text[:-2] if text.endswith(".0") else text


def split_for_task(
    task: str, codes: Sequence[int], completion: CompletionConfig | None = None, rng: np.random.Generator | None = None
) -> tuple[list[int], list[int]]:
    """(input codes, target codes) for the motion-completion tasks; input holds MASKED_CODE for
    in-between. With `rng` (training) in-between masks a random span of about
    completion.inbetween_masked of the codes; without (evaluation, generation) it keeps the
    first and last completion.inbetween_kept. Other tasks: (codes, codes)."""
    completion = completion or CompletionConfig()
    codes = [int(c) for c in codes]
    n = len(codes)
    if task == "prediction":
        if n < 2:
            raise TemplateError(f"prediction needs at least 2 codes, got {n}")
        given = min(n - 1, max(1, round(completion.prediction_given * n)))
        return codes[:given], codes[given:]
    if task == "inbetween":
        if n < 3:
            raise TemplateError(f"in-between needs at least 3 codes, got {n}")
        if rng is None:
            start = min(max(1, round(completion.inbetween_kept * n)), (n - 1) // 2)
            stop = n - start
        else:
            spread = completion.inbetween_masked_spread
            fraction = rng.uniform(completion.inbetween_masked - spread, completion.inbetween_masked + spread)
            length = min(max(1, round(fraction * n)), n - 2)
            start = int(rng.integers(1, n - length))
            stop = start + length
        return codes[:start] + [MASKED_CODE] * (stop - start) + codes[stop:], codes[start:stop]
    return codes, codes


def with_length_bounds(
    sample: TemplateSample, placeholders: frozenset[str], rng: np.random.Generator | None = None
) -> TemplateSample:
    """The sample with the range bounds a template needs, drawn around its length when unset.

    Bounds sit on a half-second grid: the upper one at or above the true length, the lower one at
    or below the frames its codes cover (what a decoded answer has), each moved outwards by 0 to
    3 grid steps with `rng` (none without), so the stated range always holds the motion."""
    low = bool(placeholders & {"min_frames", "min_seconds"}) and sample.min_frames <= 0
    high = bool(placeholders & {"max_frames", "max_seconds"}) and sample.max_frames <= 0
    if not (low or high) or sample.num_frames <= 0:
        return sample
    grid = max(1, round(sample.fps / 2))
    steps = (lambda: int(rng.integers(0, 4))) if rng is not None else (lambda: 0)
    bounds = {}
    if high:
        bounds["max_frames"] = (math.ceil(sample.num_frames / grid) + steps()) * grid
    if low:
        covered = min(sample.num_frames, len(sample.codes) * sample.frames_per_code) or sample.num_frames
        top = covered // grid * grid
        lower = top - steps() * grid
        bounds["min_frames"] = lower if lower >= sample.frames_per_code else (top or covered)
    return replace(sample, **bounds)


def fill(
    task: str,
    template_id: int,
    sample: TemplateSample | Mapping[str, Any],
    vocab: MotionVocab,
    split: str = "train",
    completion: CompletionConfig | None = None,
    rng: np.random.Generator | None = None,
) -> tuple[str, str]:
    """(input_text, target_text) of one template filled from one sample. `rng` draws what
    training varies (the in-between span, range bounds); without it both are the fixed ones."""
    template = get_template(task, template_id, split)
    sample = with_length_bounds(_as_sample(sample), template.placeholders, rng)
    source, target = split_for_task(task, sample.codes, completion, rng) if len(sample.codes) else ([], [])
    return (
        _render(template, template.input, sample, source, vocab),
        _render(template, template.output, sample, target, vocab),
    )


def fill_input(
    task: str,
    template_id: int,
    sample: TemplateSample | Mapping[str, Any],
    vocab: MotionVocab,
    split: str = "train",
    completion: CompletionConfig | None = None,
) -> str:
    """The prompt alone (what generation needs): the target's placeholders may be absent."""
    template = get_template(task, template_id, split)
    sample = _as_sample(sample)
    source = split_for_task(task, sample.codes, completion)[0] if len(sample.codes) else []
    return _render(template, template.input, sample, source, vocab)


def _as_sample(sample: TemplateSample | Mapping[str, Any]) -> TemplateSample:
    return TemplateSample(**sample) if isinstance(sample, Mapping) else sample


def _render(template: Template, text: str, sample: TemplateSample, codes: list[int], vocab: MotionVocab) -> str:
    needed = _fields(text)
    if "caption" in needed and not sample.caption.strip():
        raise TemplateError(f"{_where(template)} needs a caption; the sample has none")
    if needed & {"frames", "seconds"} and sample.num_frames <= 0:
        raise TemplateError(f"{_where(template)} needs num_frames > 0, got {sample.num_frames}")
    if needed & {"min_frames", "min_seconds"} and sample.min_frames <= 0:
        raise TemplateError(f"{_where(template)} states a lower bound; the sample has no min_frames")
    if needed & {"max_frames", "max_seconds"} and sample.max_frames <= 0:
        raise TemplateError(f"{_where(template)} states an upper bound; the sample has no max_frames")
    if "motion" in needed and not codes:
        raise TemplateError(f"{_where(template)} needs motion codes; the sample has none")
    fps = sample.fps
    # Only the fields the text uses: the LM stages render two texts per example they build.
    value = {
        "caption": lambda: sample.caption.strip(),
        "frames": lambda: str(int(sample.num_frames)),
        "seconds": lambda: format_seconds(sample.num_frames, fps),
        "min_frames": lambda: str(int(sample.min_frames)),
        "max_frames": lambda: str(int(sample.max_frames)),
        "min_seconds": lambda: format_seconds(sample.min_frames, fps, "down"),
        "max_seconds": lambda: format_seconds(sample.max_frames, fps, "up"),
        "motion": lambda: vocab.motion_to_string(codes),
    }
    return text.format(**{name: value[name]() for name in needed})


def _where(template: Template) -> str:
    return f"{template.task}/{template.split}/{template.template_id}"
