"""Token splits and the template samples the LM stages draw from them.

A token split is small (HumanML3D: ~29K motions of <= 49 int16 codes plus captions, a few tens of
MB): it is read as columns in one go (mgpt/data/token_columns.py) and kept in memory; a motion is
decoded into a `TokenItem` when an example is cut from it, and which motions can serve which task
is decided over the columns at once. A caption that covers a sub-clip [start, end) seconds is paired
with the codes of that sub-clip and its true length in frames; a whole-motion caption with all the
codes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from mgpt.data.records import Caption
from mgpt.data.schema import PairSample, decode_pair_sample
from mgpt.data.token_columns import TokenColumns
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


class TokenSplit(Sequence[TokenItem]):
    """A token split's motions in shard order: `split[i]` is motion i, decoded from the columns the
    first time it is asked for and kept (the first batch waits for its own motions only, later
    epochs for none), and `serves` / `has_caption_text` answer for every motion at once from
    lengths and captions, without decoding any."""

    def __init__(self, columns: TokenColumns) -> None:
        self.columns = columns
        self._decoded: list[TokenItem | None] = [None] * len(columns)

    @classmethod
    def of(cls, items: Sequence[TokenItem]) -> TokenSplit:
        """`items` as a split (a split is returned as it is)."""
        if isinstance(items, TokenSplit):
            return items
        items = list(items)
        return cls(
            TokenColumns.build(
                [i.id for i in items],
                [i.codes for i in items],
                [i.captions for i in items],
                [i.num_frames for i in items],
                [i.fps for i in items],
                [i.downsample for i in items],
            )
        )

    def __len__(self) -> int:
        return len(self.columns)

    def __getitem__(self, i: int) -> TokenItem:  # type: ignore[override]
        item = self._decoded[i]  # IndexError past the end
        if item is None:
            c = self.columns
            i = range(len(c))[i]
            item = TokenItem(
                c.ids[i],
                c.codes_of(i).astype(np.int64),
                c.captions_of(i),
                int(c.num_frames[i]),
                float(c.fps[i]),
                int(c.downsample[i]),
            )
            self._decoded[i] = item
        return item

    def caption_texts(self) -> list[str]:
        return self.columns.all_caption_texts()

    def num_codes(self) -> np.ndarray:
        return self.columns.num_codes()

    def has_caption_text(self) -> np.ndarray:
        """Per motion: whether any of its captions has a text that is not blank."""
        c = self.columns
        owner = np.repeat(np.arange(len(c)), np.diff(c.caption_offsets))
        return np.bincount(owner[c.caption_has_text], minlength=len(c)) > 0

    @cached_property
    def _views(self) -> _Views:
        return _Views.of(self.columns)

    def serves(self, task: str) -> np.ndarray:
        """Per motion: whether a train template of `task` fits one of its views (what
        `fitting_templates` says of each view, asked once per kind of view)."""
        views = self._views
        kinds, which = views.kinds
        fit = [bool(_fitting_ids(task, "train", bool(k & 1), bool(k & 2), k >> 2)) for k in kinds.tolist()]
        return np.bincount(views.motion[np.array(fit, dtype=bool)[which]], minlength=len(self)) > 0


@dataclass(frozen=True)
class _Views:
    """Every view `TokenItem.views` gives, over a whole split: the motion it is cut from, whether
    its caption has text, and its length in frames and in codes."""

    motion: np.ndarray
    has_text: np.ndarray
    num_frames: np.ndarray
    num_codes: np.ndarray

    @classmethod
    def of(cls, c: TokenColumns) -> _Views:
        per_motion = np.diff(c.caption_offsets)
        owner = np.repeat(np.arange(len(c)), per_motion)
        frames, fps, step, codes = c.num_frames[owner], c.fps[owner], c.downsample[owner], c.num_codes()[owner]
        whole = ~(c.caption_end > c.caption_start)
        # int() of the seconds times the frame rate, as TokenItem.views takes it (toward zero).
        first = (c.caption_start * fps).astype(np.int64)
        stop = np.minimum((c.caption_end * fps).astype(np.int64), frames)
        sub_codes = _slice_length(first // step, stop // step, codes)
        bare = np.flatnonzero(per_motion == 0)  # a motion without captions: one caption-less whole view
        return cls(
            motion=np.concatenate([owner, bare]),
            has_text=np.concatenate([c.caption_has_text, np.zeros(len(bare), dtype=bool)]),
            num_frames=np.concatenate([np.where(whole, frames, stop - first), c.num_frames[bare]]),
            num_codes=np.concatenate([np.where(whole, codes, sub_codes), c.num_codes()[bare]]),
        )

    @cached_property
    def kinds(self) -> tuple[np.ndarray, np.ndarray]:
        """The distinct kinds of view (caption or not, length or not, number of codes; packed as
        has_text + 2 * has_frames + 4 * num_codes) and each view's kind: a fit depends on nothing else."""
        packed = self.has_text.astype(np.int64) + 2 * (self.num_frames > 0) + 4 * self.num_codes
        kinds, which = np.unique(packed, return_inverse=True)
        return kinds, which.reshape(-1)


def _slice_length(start: np.ndarray, stop: np.ndarray, n: np.ndarray) -> np.ndarray:
    """len(seq[start:stop]) for sequences of length n, Python's slice rules (negative ends count
    from the back, both clipped to 0..n)."""

    def clip(i: np.ndarray) -> np.ndarray:
        return np.clip(np.where(i < 0, i + n, i), 0, n)

    return np.maximum(clip(stop) - clip(start), 0)


def open_token_set(root: str | Path) -> TokenShardSet:
    """A token-shard folder or URL, checked on open (mgpt.data.integrity)."""
    return TokenShardSet(root, TOKEN_KIND, TokenDataError)


def load_token_split(root: str | Path | TokenShardSet, split: str) -> TokenSplit:
    """Every motion of one split of a token-shard folder (or of a set already open), in shard order."""
    shard_set = root if isinstance(root, TokenShardSet) else open_token_set(root)
    items = TokenSplit(shard_set.columns(split))
    if not len(items):
        raise TokenDataError(f"split {split!r} of {shard_set.root} holds no motions")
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


def _fits(task: str, placeholders: frozenset[str], has_caption: bool, has_frames: bool, num_codes: int) -> bool:
    """Whether `fill` can render a template of `task` with these placeholders from a sample with
    (or without) a caption and a length, and this many codes (the same rules it enforces)."""
    if "caption" in placeholders and not has_caption:
        return False
    if placeholders & LENGTH_PLACEHOLDERS and not has_frames:
        return False
    return "motion" not in placeholders or _splits(task, num_codes)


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
    return list(_fitting_ids(task, split, bool(sample.caption.strip()), sample.num_frames > 0, len(sample.codes)))


@lru_cache(maxsize=16384)
def _fitting_ids(task: str, split: str, has_caption: bool, has_frames: bool, num_codes: int) -> tuple[int, ...]:
    """A fit depends on these alone: worked out once per combination, not for every example."""
    groups = _placeholder_groups(task, split)
    return tuple(i for needed, ids in groups if _fits(task, needed, has_caption, has_frames, num_codes) for i in ids)


def draw_template_sample(
    item: TokenItem, task: str, rng: np.random.Generator, split: str = "train"
) -> tuple[int, TemplateSample]:
    """A random (template id, sample view) of `task` that fits; TemplateError when none does."""
    choices = [(view, ids) for view in item.views() if (ids := fitting_templates(task, view, split))]
    if not choices:
        raise TemplateError(f"motion {item.id} can serve no template of task {task}")
    view, ids = choices[int(rng.integers(len(choices)))]
    return ids[int(rng.integers(len(ids)))], view
