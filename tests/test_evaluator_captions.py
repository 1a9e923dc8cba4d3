"""The evaluator stage's caption summary: made by the shard build, used at start instead of reading
every caption and fitting the tagger, refused when damaged, and not needed by older sets."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from mgpt.cli import main as mgpt_main
from mgpt.data.config import DataConfig
from mgpt.data.integrity import ShardSetError
from mgpt.data.procedural import ProceduralConfig, iter_records
from mgpt.data.records import Caption
from mgpt.data.shards import ShardBuildOptions, build_motion_shards
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.evaluator.pos_tagger import CaptionTagger
from mgpt.stages import evaluator_data
from mgpt.stages.evaluator_captions import CAPTIONS_FILE, TAGGER_FILE, CaptionSummaryError, write_evaluator_captions
from mgpt.stages.evaluator_data import EvaluatorData


def _records(n: int = 80):
    """Procedural motions, half of their captions without tokens (the tagger tags those), a few
    motions without any caption (left out of the pairs)."""
    out = []
    for i, rec in enumerate(iter_records(ProceduralConfig(num_motions=n, seed=3, split_fractions=(0.7, 0.3, 0.0)))):
        if i % 2:
            rec.captions = [Caption(c.text, [], c.start, c.end) for c in rec.captions]
        if i % 9 == 0:
            rec.captions = []
        out.append(rec)
    return out


def _build(out: Path, extras: bool) -> Path:
    build_motion_shards(
        _records(),
        out,
        ShardBuildOptions(min_frames=20),
        source={"kind": "procedural"},
        command=["test"],
        extras=write_evaluator_captions if extras else None,
    )
    return out


@pytest.fixture(scope="module")
def sets(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("captions")
    return _build(root / "with", extras=True), _build(root / "without", extras=False)


def _data(shards: Path, **changes) -> EvaluatorData:
    cfg = DataConfig(shards=str(shards), window=None, batch_size=8, num_workers=0)
    return EvaluatorData(replace(cfg, **changes), EvaluatorConfig())


def test_the_build_stores_what_the_stage_would_work_out(sets, monkeypatch):
    with_summary, without = sets
    manifest = json.loads((with_summary / "manifest.json").read_text())
    assert set(manifest["extras"]) == {CAPTIONS_FILE, TAGGER_FILE}
    assert "extras" not in json.loads((without / "manifest.json").read_text())

    worked_out = _data(without)
    # With the summary the start reads no caption and fits nothing.
    monkeypatch.setattr(evaluator_data, "_captioned", lambda *_: pytest.fail("read every caption"))
    monkeypatch.setattr(CaptionTagger, "fit", lambda *_, **__: pytest.fail("fitted the tagger"))
    stored = _data(with_summary)
    assert stored.val_items == worked_out.val_items and len(stored.val_items) < 24  # uncaptioned left out
    assert stored.datamodule.train_set.items == worked_out.datamodule.train_set.items
    assert stored.vocab.words == worked_out.vocab.words
    caption = "a person walks forward then turns left"
    assert stored.tagger.tag(caption) == worked_out.tagger.tag(caption)
    a, b = (next(iter(d.datamodule.train_dataloader())) for d in (stored, worked_out))
    assert a["ids"] == b["ids"]
    assert torch.equal(a["word_ids"], b["word_ids"]) and torch.equal(a["motion"], b["motion"])


def test_an_older_set_or_another_seed_works_everything_out_and_says_so(sets, caplog):
    with_summary, without = sets
    with caplog.at_level(logging.INFO, logger="mgpt.stages.evaluator_captions"):
        old = _data(without)
    assert f"{CAPTIONS_FILE} of {without} is absent" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="mgpt.stages.evaluator_captions"):
        other_seed = _data(with_summary, seed=5)
    assert "was made for seed 0" in caplog.text and "this run uses seed 5" in caplog.text
    assert old.val_items == other_seed.val_items and other_seed.tagger is not None


def test_a_damaged_or_missing_summary_is_refused(sets, tmp_path, capsys):
    root = _build(tmp_path / "s", extras=True)
    path = root / TAGGER_FILE
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01  # same size: opening the set passes, reading the tagger does not
    path.write_bytes(bytes(data))
    with pytest.raises(CaptionSummaryError, match=rf"{TAGGER_FILE} is damaged: its SHA-256 differs"):
        _data(root)
    assert mgpt_main(["verify", str(root)]) == 2
    assert f"{TAGGER_FILE}: missing or its SHA-256 differs" in capsys.readouterr().err
    (root / CAPTIONS_FILE).unlink()
    with pytest.raises(ShardSetError, match=rf"missing: {CAPTIONS_FILE}"):
        _data(root)


def test_encoded_captions_are_kept_up_to_the_bound(monkeypatch):
    from mgpt.evaluator.words import END, START, UNKNOWN, WordVocabulary, encode_captions
    from mgpt.stages.evaluator_data import CaptionEncoder

    monkeypatch.setattr(evaluator_data, "_KEPT_CAPTIONS", 2)
    vocab = WordVocabulary([START, END, UNKNOWN, "walk", "person"])
    encoder = CaptionEncoder(vocab, None, max_words=5)
    captions = [(f"caption {i}", ["person/NOUN", "walk/VERB", "x/ADJ"][: 1 + i % 3]) for i in range(5)]
    for _ in range(2):  # the second time partly from what was kept
        out = encoder([t for t, _ in captions], [k for _, k in captions])
        expected = encode_captions([k for _, k in captions], vocab, 5)
        assert torch.equal(out["word_ids"], expected.word_ids) and torch.equal(out["pos_onehot"], expected.pos_onehot)
        assert torch.equal(out["text_lengths"], expected.lengths)
    assert len(encoder._kept) == 2
