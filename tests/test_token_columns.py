"""Token splits read as columns: the same motions as the shards, the same decisions about which
motion serves which task as motion-by-motion checks (so the LM stages train on the same batches),
refusal of damaged or inconsistent columns files, and the fallback for sets built without them."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from lm_stage_fakes import CODEBOOK, fake_token_sample, write_token_shards

from mgpt.data.records import Caption
from mgpt.data.schema import SchemaError, TokenSample
from mgpt.data.token_columns import TokenColumns, columns_file
from mgpt.data.token_shards import TokenShardSet
from mgpt.hashing import sha256_file
from mgpt.lm.config import LMConfig
from mgpt.lm.stage_config import PRETRAIN_OBJECTIVES
from mgpt.lm.stage_vocab import build_stage_vocab
from mgpt.stages.instruct_data import InstructFromTokens
from mgpt.stages.lm_setup import load_items
from mgpt.stages.pretrain_data import PretrainMixture
from mgpt.stages.token_data import TokenDataError, TokenSplit, fitting_templates, known_tasks, load_token_split

LM = LMConfig(preset="tiny", text_vocab_size=300, dropout_rate=0.0)


def odd_samples(n: int = 120) -> list[TokenSample]:
    """Fake motions with every kind of caption a view can come from: whole, sub-clip, blank,
    sub-clips past the end, before the start of the codes, one frame long, reversed, negative;
    motions without captions, with one code and with none."""
    out = []
    for i in range(n):
        s = fake_token_sample(i, "train", captioned=i % 7 != 0)
        seconds = s.meta.num_frames / 20.0
        extra = {
            0: [Caption("  ", [], 0.5, 1.0), Caption("a short middle", [], 0.3, 0.6)],
            1: [Caption("past the end", [], seconds + 1, seconds + 3)],
            2: [Caption("one frame", [], 1.0, 1.05), Caption("the last moment", [], seconds - 0.05, seconds)],
            3: [Caption("reversed", [], 2.0, 1.0), Caption("starts early", [], -0.5, 1.0)],
        }.get(i % 6, [])
        codes = s.codes[: (1 if i % 11 == 0 else 0)] if i % 11 == 0 or i % 13 == 0 else s.codes
        out.append(TokenSample(meta=s.meta, codes=codes, captions=s.captions + extra))
    return out


def item_serves(item, task: str) -> bool:
    """The motion-by-motion rule: a train template of the task fits one of the motion's views."""
    return any(fitting_templates(task, view) for view in item.views())


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    return load_token_split(write_token_shards(tmp_path_factory.mktemp("odd"), {"train": odd_samples()}), "train")


def test_the_views_over_the_split_are_each_motions_views(split):
    views = split._views
    for row in range(len(split)):
        mine = np.flatnonzero(views.motion == row)
        want = [(bool(v.caption.strip()), v.num_frames, len(v.codes)) for v in split[row].views()]
        got = [(bool(views.has_text[j]), int(views.num_frames[j]), int(views.num_codes[j])) for j in mine]
        assert got == want, split[row].id


def test_every_task_is_served_by_the_motions_that_serve_it_one_by_one(split):
    items = [split[i] for i in range(len(split))]
    for task in known_tasks():
        want = np.array([item_serves(item, task) for item in items])
        assert np.array_equal(split.serves(task), want), task
        assert 0 < want.sum() < len(items), task  # the data has motions on both sides of each rule


def test_the_pretraining_mixture_serves_what_each_motion_can(split):
    vocab = build_stage_vocab(LM, CODEBOOK, split.caption_texts())
    mixture = PretrainMixture(split, vocab, LM, {name: 1.0 for name in PRETRAIN_OBJECTIVES})
    for row in range(len(split)):
        item = split[row]
        captioned = any(c.text.strip() for c in item.captions)
        for j, objective in enumerate(mixture.objectives):
            if not len(item.codes):
                want = False
            elif objective in ("t2m", "m2t"):
                want = item_serves(item, objective)
            else:
                want = objective == "span_motion" or captioned
            assert mixture.serves[row, j] == want, (item.id, objective)
    assert mixture.unusable == sum(1 for row in range(len(split)) if not len(split[row].codes))


def test_a_list_of_items_gives_the_same_data_as_the_split(split):
    vocab = build_stage_vocab(LM, CODEBOOK, split.caption_texts())
    as_list = [split[i] for i in range(len(split))]
    for sampling in ("balanced", "natural"):
        a = InstructFromTokens(split, vocab, LM, None, sampling, None, seed=3)
        b = InstructFromTokens(as_list, vocab, LM, None, sampling, None, seed=3)
        assert a.tasks == b.tasks and np.array_equal(a.pool, b.pool)
        for key in [(i, e) for i in range(0, len(a), 7) for e in range(2)]:
            assert a[key] == b[key]


def test_the_items_are_the_samples(tmp_path):
    samples = odd_samples(30)
    split = load_token_split(write_token_shards(tmp_path, {"train": samples}), "train")
    assert len(split) == 30 and split[-1].id == samples[-1].id
    for item, sample in zip(split, samples, strict=True):
        assert item.id == sample.id and item.codes.dtype == np.int64
        assert np.array_equal(item.codes, sample.codes)
        assert (item.num_frames, item.fps, item.downsample) == (sample.meta.num_frames, 20.0, 4)
        assert [(c.text, c.start, c.end, c.tokens) for c in item.captions] == [
            (c.text, c.start, c.end, []) for c in sample.captions
        ]
    assert split.caption_texts() == [c.text for s in samples for c in s.captions]
    with pytest.raises(IndexError):
        split[30]


def test_a_set_without_columns_reads_the_same_motions_and_says_so(tmp_path, caplog):
    samples = odd_samples(40)
    new = load_token_split(write_token_shards(tmp_path / "new", {"train": samples}), "train")
    with caplog.at_level(logging.INFO, logger="mgpt.data.token_shards"):
        old = load_token_split(write_token_shards(tmp_path / "old", {"train": samples}, columns=False), "train")
    assert "has no token_columns-train.tar" in caplog.text and "rebuild the token shards" in caplog.text
    for task in known_tasks():
        assert np.array_equal(new.serves(task), old.serves(task))
    for a, b in zip(new, old, strict=True):
        assert a.id == b.id and np.array_equal(a.codes, b.codes) and a.captions == b.captions


def test_a_damaged_columns_file_is_refused(tmp_path):
    root = write_token_shards(tmp_path, {"train": odd_samples(20)})
    path = root / columns_file("train")
    data = bytearray(path.read_bytes())
    data[700] ^= 0xFF  # same size, other bytes
    path.write_bytes(bytes(data))
    with pytest.raises(TokenDataError, match="SHA-256 differs"):
        load_token_split(root, "train")


def _replace_columns(root, columns: TokenColumns) -> None:
    """Write other columns and record them in the manifest, as a faulty builder would."""
    path = root / columns_file("train")
    columns.write(path)
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["extras"][path.name] = {"bytes": path.stat().st_size, "sha256": sha256_file(path)}
    (root / "manifest.json").write_text(json.dumps(manifest))


def test_columns_that_disagree_with_the_manifest_or_themselves_are_refused(tmp_path):
    samples = odd_samples(20)
    root = write_token_shards(tmp_path, {"train": samples})
    _replace_columns(root, TokenColumns.from_samples(samples[:-1]))
    with pytest.raises(TokenDataError, match="holds 19 samples, the manifest says 20"):
        load_token_split(root, "train")
    good = TokenColumns.from_samples(samples)
    bad_offsets = good.code_offsets.copy()
    bad_offsets[-1] += 3
    _replace_columns(root, TokenColumns(**{**good.__dict__, "code_offsets": bad_offsets}))
    with pytest.raises(TokenDataError, match="code_offsets do not cut"):
        load_token_split(root, "train")
    _replace_columns(root, TokenColumns(**{**good.__dict__, "fps": good.fps[:-1]}))
    with pytest.raises(TokenDataError, match="fps has 19 entries, expected 20"):
        TokenShardSet(root, error=TokenDataError).columns("train")


def test_non_finite_caption_times_are_refused_when_columns_are_made():
    sample = fake_token_sample(0, "train")
    sample.captions.append(Caption("never", [], float("nan"), 1.0))
    with pytest.raises(SchemaError, match="train0000.*not a finite number"):
        TokenColumns.from_samples([sample])


def test_codes_outside_the_codebook_name_their_motion(tmp_path):
    from omegaconf import OmegaConf

    samples = odd_samples(10)
    samples[6].codes[0] = CODEBOOK  # one past the end
    root = write_token_shards(tmp_path, {"train": samples})
    cfg = OmegaConf.create({"data": {"shards": str(root)}})
    with pytest.raises(TokenDataError, match=f"motion {samples[6].id} has codes outside 0..{CODEBOOK - 1}"):
        load_items(cfg, "train", CODEBOOK)
    assert isinstance(load_items(cfg, "train", CODEBOOK + 1), TokenSplit)
