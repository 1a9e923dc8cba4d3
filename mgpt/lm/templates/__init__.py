"""Instruction templates for every task of the protocol, stored as data (templates.json).

Each task has `train` phrasings and `heldout` phrasings that training never sees (the zero-shot
test). An entry is {"input": ..., "output": ...} with placeholders {caption}, {motion}, {frames}
and {seconds}. Lengths are always the TRUE length of the motion: frames at the motion's own frame
rate, or seconds (the reference implementation stated motion tokens at training time and frames
at test time).

What {motion} stands for depends on the task: the whole motion (t2m-like tasks, m2t), the first
20% of the codes in the input and the rest in the output (prediction), or the motion with its
middle 50% masked in the input and that middle in the output (in-between).
"""

from __future__ import annotations

import json
import string
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any

from mgpt.lm.vocab import MASKED_CODE, MotionVocab

SPLITS = ("train", "heldout")
PLACEHOLDERS = frozenset({"caption", "motion", "frames", "seconds"})
# Motion prediction is given the first 20% of the codes; in-between keeps the first and last 25%.
PREDICTION_GIVEN = 0.2
INBETWEEN_KEPT = 0.25


class TemplateError(ValueError):
    """Unknown task/template, malformed template data, or a sample that cannot fill a template."""


@dataclass
class TemplateSample:
    """What a template is filled from. `codes` are motion codes (0..K-1); num_frames is the true
    length of the motion in frames at `fps`."""

    caption: str = ""
    codes: Sequence[int] = ()
    num_frames: int = 0
    fps: float = 20.0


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


def _fields(text: str) -> frozenset[str]:
    return frozenset(name for _, name, _, _ in string.Formatter().parse(text) if name is not None)


@lru_cache(maxsize=1)
def _load_data() -> dict[str, Any]:
    raw = resources.files("mgpt.lm.templates").joinpath("templates.json").read_text(encoding="utf-8")
    data = json.loads(raw)
    if data.get("format_version") != 1:
        raise TemplateError(f"templates.json format_version {data.get('format_version')} is not 1")
    for task, spec in data["tasks"].items():
        if spec.get("answer") not in ("motion", "text"):
            raise TemplateError(f"task {task}: answer must be 'motion' or 'text'")
        for split in SPLITS:
            for entry in spec[split]:
                unknown = (_fields(entry["input"]) | _fields(entry["output"])) - PLACEHOLDERS
                if unknown:
                    raise TemplateError(f"task {task}: unknown placeholder(s) {sorted(unknown)} in {entry}")
    return data


def task_names() -> list[str]:
    return list(_load_data()["tasks"])


def answer_kind(task: str) -> str:
    """'motion' or 'text': what the model must answer for `task`."""
    return _task_spec(task)["answer"]


def _task_spec(task: str) -> dict[str, Any]:
    tasks = _load_data()["tasks"]
    if task not in tasks:
        raise TemplateError(f"unknown task {task!r}; known: {', '.join(tasks)}")
    return tasks[task]


def load_templates(split: str = "train") -> dict[str, list[Template]]:
    """Every task's templates of one split, by task name; template_id is the index in the list."""
    if split not in SPLITS:
        raise TemplateError(f"split must be one of {SPLITS}, got {split!r}")
    return {
        task: [Template(task, i, split, e["input"], e["output"]) for i, e in enumerate(spec[split])]
        for task, spec in _load_data()["tasks"].items()
    }


def get_template(task: str, template_id: int, split: str = "train") -> Template:
    entries = _task_spec(task)[split] if split in SPLITS else None
    if entries is None:
        raise TemplateError(f"split must be one of {SPLITS}, got {split!r}")
    if not 0 <= template_id < len(entries):
        raise TemplateError(f"task {task} has {len(entries)} {split} templates; no template_id {template_id}")
    e = entries[template_id]
    return Template(task, template_id, split, e["input"], e["output"])


def format_seconds(num_frames: int, fps: float) -> str:
    """Seconds with one decimal, without a trailing '.0' ('4.5', '6')."""
    text = f"{num_frames / fps:.1f}"
    return text[:-2] if text.endswith(".0") else text


def split_for_task(task: str, codes: Sequence[int]) -> tuple[list[int], list[int]]:
    """(input codes, target codes) for the motion-completion tasks; input holds MASKED_CODE for
    in-between. Other tasks: (codes, codes)."""
    codes = [int(c) for c in codes]
    n = len(codes)
    if task == "prediction":
        if n < 2:
            raise TemplateError(f"prediction needs at least 2 codes, got {n}")
        given = min(n - 1, max(1, round(PREDICTION_GIVEN * n)))
        return codes[:given], codes[given:]
    if task == "inbetween":
        if n < 3:
            raise TemplateError(f"in-between needs at least 3 codes, got {n}")
        kept = max(1, round(INBETWEEN_KEPT * n))
        kept = min(kept, (n - 1) // 2)
        middle = codes[kept : n - kept]
        return codes[:kept] + [MASKED_CODE] * len(middle) + codes[n - kept :], middle
    return codes, codes


def fill(
    task: str,
    template_id: int,
    sample: TemplateSample | Mapping[str, Any],
    vocab: MotionVocab,
    split: str = "train",
) -> tuple[str, str]:
    """(input_text, target_text) of one template filled from one sample."""
    template = get_template(task, template_id, split)
    sample = _as_sample(sample)
    source, target = split_for_task(task, sample.codes) if len(sample.codes) else ([], [])
    return (
        _render(template, template.input, sample, source, vocab),
        _render(template, template.output, sample, target, vocab),
    )


def fill_input(
    task: str, template_id: int, sample: TemplateSample | Mapping[str, Any], vocab: MotionVocab, split: str = "train"
) -> str:
    """The prompt alone (what generation needs): the target's placeholders may be absent."""
    template = get_template(task, template_id, split)
    sample = _as_sample(sample)
    source = split_for_task(task, sample.codes)[0] if len(sample.codes) else []
    return _render(template, template.input, sample, source, vocab)


def _as_sample(sample: TemplateSample | Mapping[str, Any]) -> TemplateSample:
    return TemplateSample(**sample) if isinstance(sample, Mapping) else sample


def _render(template: Template, text: str, sample: TemplateSample, codes: list[int], vocab: MotionVocab) -> str:
    needed = _fields(text)
    where = f"{template.task}/{template.split}/{template.template_id}"
    if "caption" in needed and not sample.caption.strip():
        raise TemplateError(f"{where} needs a caption; the sample has none")
    if needed & {"frames", "seconds"} and sample.num_frames <= 0:
        raise TemplateError(f"{where} needs num_frames > 0, got {sample.num_frames}")
    if "motion" in needed and not codes:
        raise TemplateError(f"{where} needs motion codes; the sample has none")
    values = {
        "caption": sample.caption.strip(),
        "frames": str(int(sample.num_frames)),
        "seconds": format_seconds(sample.num_frames, sample.fps) if sample.num_frames > 0 else "",
        "motion": vocab.motion_to_string(codes) if "motion" in needed else "",
    }
    return text.format(**values)
