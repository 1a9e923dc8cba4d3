"""Token shards, held in memory, and the template samples the LM stages draw from them.

A token split is small (HumanML3D: ~29K motions of <= 49 int16 codes plus captions, a few tens of
MB), so it is read once, sequentially, and kept in memory; every example is then cut from it by
index. A caption that covers a sub-clip [start, end) seconds is paired with the codes of that
sub-clip and its true length in frames; a whole-motion caption with all the codes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from mgpt.data.collector import collector_paused
from mgpt.data.records import Caption
from mgpt.data.schema import PairSample, decode_pair_sample
from mgpt.data.token_shards import PAIR_SHARDS_KIND, TOKEN_SHARDS_KIND, TokenShardSet
from mgpt.lm.templates import PLACEHOLDERS, Template, TemplateError, TemplateSample, load_templates, split_for_task

TOKEN_KIND, PAIR_KIND = TOKEN_SHARDS_KIND, PAIR_SHARDS_KIND
# Placeholders that state a length (exact or a bound derived from it).
LENGTH_PLACEHOLDERS = PLACEHOLDERS - {"caption", "motion"}


class TokenDataError(ValueError):
    """A token or pair shard folder that cannot be used (missing, wrong kind, bad contents)."""


@dataclass
class TokenItem:
    """One tokenised motion: codes over the whole motion and every caption it has."""

    id: str
    codes: np.ndarray  # (N,) int64
    captions: list[Caption]
    num_frames: int  # true length of the motion, frames at `fps`
    fps: float
    downsample: int  # frames per code

    def whole(self, caption: str = "") -> TemplateSample:
        return TemplateSample(
            caption=caption, codes=self.codes, num_frames=self.num_frames, fps=self.fps, frames_per_code=self.downsample
        )

    def views(self) -> list[TemplateSample]:
        """One sample per caption (sub-clip captions get the sub-clip's codes and frames); a motion
        without captions gives one caption-less sample."""
        if not self.captions:
            return [self.whole()]
        out = []
        for cap in self.captions:
            if cap.whole:
                out.append(self.whole(cap.text))
                continue
            first = int(cap.start * self.fps)
            stop = min(int(cap.end * self.fps), self.num_frames)
            codes = self.codes[first // self.downsample : stop // self.downsample]
            out.append(
                TemplateSample(
                    caption=cap.text,
                    codes=codes,
                    num_frames=stop - first,
                    fps=self.fps,
                    frames_per_code=self.downsample,
                )
            )
        return out


def read_manifest(root: str | Path, kind: str) -> dict:
    """The checked manifest of a token or pair shard folder (mgpt.data.integrity) or URL (mgpt.data.remote)."""
    return TokenShardSet(root, kind, TokenDataError).manifest


def codebook_size_of(manifest: dict) -> int | None:
    """The tokenizer's codebook size recorded in a token-shard manifest, if it records one."""
    tokenizer = manifest.get("tokenizer")
    if isinstance(tokenizer, dict) and isinstance(tokenizer.get("codebook_size"), int):
        return tokenizer["codebook_size"]
    return None


def load_token_split(root: str | Path, split: str) -> list[TokenItem]:
    """Every motion of one split of a token-shard folder, in shard order."""
    samples = TokenShardSet(root, TOKEN_KIND, TokenDataError).read_split(split)
    items = [
        TokenItem(
            s.meta.id,
            s.codes.astype(np.int64),
            list(s.captions),
            int(s.meta.num_frames),
            float(s.meta.fps),
            int(s.meta.downsample),
        )
        for s in samples
    ]
    if not items:
        raise TokenDataError(f"split {split!r} of {root} holds no motions")
    return items


def load_pair_split(root: str | Path, split: str) -> list[PairSample]:
    pairs = [decode_pair_sample(m) for m in TokenShardSet(root, PAIR_KIND, TokenDataError).iter_members(split)]
    if not pairs:
        raise TokenDataError(f"split {split!r} of {root} holds no instruction pairs")
    return pairs


# --------------------------------------------------------------------------- template fitting


@lru_cache(maxsize=4)
def _templates(split: str) -> dict[str, list[Template]]:
    return load_templates(split)


def known_tasks() -> list[str]:
    return list(_templates("train"))


def check_tasks(tasks: Sequence[str] | None) -> list[str]:
    """The tasks to train on (all when None), refusing names the templates do not define."""
    known = known_tasks()
    if tasks is None:
        return known
    unknown = [t for t in tasks if t not in known]
    if unknown or not tasks:
        raise TokenDataError(f"data.tasks: unknown task(s) {unknown or '(empty list)'}; known: {', '.join(known)}")
    return list(dict.fromkeys(tasks))


def fits(task: str, placeholders: frozenset[str], sample: TemplateSample) -> bool:
    """Whether `fill` can render a template of `task` with these placeholders from this sample
    (the same rules it enforces)."""
    if "caption" in placeholders and not sample.caption.strip():
        return False
    if placeholders & LENGTH_PLACEHOLDERS and sample.num_frames <= 0:
        return False
    return "motion" not in placeholders or _splits(task, len(sample.codes))


@lru_cache(maxsize=4096)
def _splits(task: str, num_codes: int) -> bool:
    """Whether `split_for_task` gives `task` a non-empty input and target from this many codes
    (without an rng it looks at the number of codes only)."""
    if num_codes == 0:
        return False
    try:
        source, target = split_for_task(task, [0] * num_codes)
    except TemplateError:
        return False
    return bool(source) and bool(target)


@lru_cache(maxsize=64)
def _placeholder_groups(task: str, split: str) -> tuple[tuple[frozenset[str], tuple[int, ...]], ...]:
    """The task's templates grouped by the placeholders they use (a fit depends on nothing else)."""
    groups: dict[frozenset[str], list[int]] = {}
    for t in _templates(split)[task]:
        groups.setdefault(t.placeholders, []).append(t.template_id)
    return tuple((k, tuple(v)) for k, v in groups.items())


def fitting_templates(task: str, sample: TemplateSample, split: str = "train") -> list[int]:
    """Ids of the templates of `task` (in `split`) that this sample can fill."""
    return [i for needed, ids in _placeholder_groups(task, split) if fits(task, needed, sample) for i in ids]


def can_serve(item: TokenItem, task: str) -> bool:
    return any(fitting_templates(task, view) for view in item.views())


@dataclass
class Eligibility:
    """For each task, the indices of the motions that can serve it."""

    by_task: dict[str, list[int]] = field(default_factory=dict)

    @classmethod
    def of(cls, items: Sequence[TokenItem], tasks: Sequence[str]) -> Eligibility:
        with collector_paused():  # a sample view per caption and task, none kept
            return cls({task: [i for i, item in enumerate(items) if can_serve(item, task)] for task in tasks})

    def usable_tasks(self) -> list[str]:
        return [t for t, idx in self.by_task.items() if idx]


def draw_template_sample(
    item: TokenItem, task: str, rng: np.random.Generator, split: str = "train"
) -> tuple[int, TemplateSample]:
    """A random (template id, sample view) of `task` that fits; TemplateError when none does."""
    choices = [(view, ids) for view in item.views() if (ids := fitting_templates(task, view, split))]
    if not choices:
        raise TemplateError(f"motion {item.id} can serve no template of task {task}")
    view, ids = choices[int(rng.integers(len(choices)))]
    return ids[int(rng.integers(len(ids)))], view
