"""Instruction-pair shards: templates filled from token shards once, offline, deterministically.

For every motion (in id order) and draw d < draws_per_motion, a generator seeded by
(seed, crc32(motion id), d) picks a task among those the motion can serve, a train template and
a caption; the pair stores the rendered prompt and answer (motion tokens inline as text), the
task and the template id. The same token shards, seed and draws give byte-identical shards.

Layout (like every shard folder): <out>/manifest.json and <out>/<split>/shard-XXXXXX.tar with an
index of member offsets next to each tar. The folder is locked, built beside <out> and moved into
place when complete (mgpt/data/build_output.py).
"""

from __future__ import annotations

import json
import zlib
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mgpt.data.build_output import StagedOutput
from mgpt.data.schema import SCHEMA_VERSION, PairSample, encode_pair_sample
from mgpt.data.shards import ShardRule, file_entry
from mgpt.data.tario import write_tar
from mgpt.lm.templates import fill
from mgpt.lm.vocab import MASKED_CODE, MOTION_END, MOTION_MASK, MOTION_START, VocabError, motion_token
from mgpt.progress import progress
from mgpt.stages.token_data import (
    PAIR_KIND,
    TokenDataError,
    TokenItem,
    TokenSplit,
    check_tasks,
    draw_template_sample,
)


class MotionStringer:
    """Renders motion strings exactly as MotionVocab.motion_to_string, without a text tokenizer
    (pair shards are built before any vocabulary exists)."""

    def __init__(self, codebook_size: int) -> None:
        self.codebook_size = int(codebook_size)

    def motion_to_string(self, codes: Sequence[int]) -> str:
        parts = []
        for c in (int(c) for c in codes):
            if c == MASKED_CODE:
                parts.append(MOTION_MASK)
            elif 0 <= c < self.codebook_size:
                parts.append(motion_token(c))
            else:
                raise VocabError(f"motion code {c} outside 0..{self.codebook_size - 1}")
        return MOTION_START + "".join(parts) + MOTION_END


def build_pairs(
    items: Sequence[TokenItem], codebook_size: int, seed: int, draws_per_motion: int, tasks: Sequence[str] | None = None
) -> list[PairSample]:
    """`draws_per_motion` pairs of every motion that can serve one of `tasks` (all when None)."""
    if draws_per_motion < 1:
        raise TokenDataError(f"draws_per_motion must be at least 1, got {draws_per_motion}")
    wanted = check_tasks(tasks)
    stringer = MotionStringer(codebook_size)
    split = TokenSplit.of(items)
    serves = {t: split.serves(t) for t in wanted}
    pairs = []
    for row in progress(
        sorted(range(len(split)), key=lambda i: split.columns.ids[i]),
        desc="build_instruction_pairs",
        unit="motions",
        leave=False,
    ):
        served = [t for t in wanted if serves[t][row]]
        if not served:
            continue
        item = split[row]
        for draw in range(draws_per_motion):
            rng = np.random.default_rng([seed, zlib.crc32(item.id.encode()), draw])
            task = served[int(rng.integers(len(served)))]
            template_id, sample = draw_template_sample(item, task, rng)
            source, target = fill(task, template_id, sample, stringer, rng=rng)
            pairs.append(
                PairSample(
                    id=f"{item.id}#{draw}",
                    task=task,
                    template_id=str(template_id),
                    input=source,
                    target=target,
                    motion_id=item.id,
                )
            )
    return pairs


def write_pair_shards(
    pairs_by_split: dict[str, list[PairSample]],
    out: str | Path,
    *,
    seed: int,
    rule: ShardRule | None = None,
    shards_per_split: int | None = None,
    provenance: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write every split's pairs (shuffled with (seed, split) across shards) and the manifest."""
    if not any(pairs_by_split.values()):
        raise TokenDataError("no instruction pair to write (no motion could serve the tasks)")
    with StagedOutput(out, False, TokenDataError, "pair shard set") as output:
        splits = _write_splits(pairs_by_split, output.staging, seed, rule or ShardRule(), shards_per_split)
        manifest = {
            "kind": PAIR_KIND,
            "schema_version": SCHEMA_VERSION,
            "seed": seed,
            "splits": splits,
            **(provenance or {}),
        }
        (output.staging / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        output.commit()
    return manifest


def _write_splits(
    pairs_by_split: dict[str, list[PairSample]], root: Path, seed: int, rule: ShardRule, shards_per_split: int | None
) -> dict[str, Any]:
    splits: dict[str, Any] = {}
    for split, pairs in sorted(pairs_by_split.items()):
        if not pairs:
            continue
        order = np.random.default_rng([seed, zlib.crc32(split.encode())]).permutation(len(pairs))
        n_shards = min(shards_per_split or rule.num_shards(len(pairs)), len(pairs))
        (root / split).mkdir(parents=True, exist_ok=True)
        shards = []
        for s in range(n_shards):
            chunk = [pairs[i] for i in order[s * len(pairs) // n_shards : (s + 1) * len(pairs) // n_shards]]
            rel = f"{split}/shard-{s:06d}.tar"
            write_tar(root / rel, (encode_pair_sample(p) for p in chunk))
            shards.append({"path": rel, "samples": len(chunk), **file_entry(root, rel)})
        splits[split] = {
            "samples": len(pairs),
            "tasks": dict(sorted(Counter(p.task for p in pairs).items())),
            "shards": shards,
        }
    return splits
