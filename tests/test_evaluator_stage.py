"""`stage=evaluator` end to end: a tiny evaluator trained on procedural shards separates matched
from mismatched pairs on held-out motions; word files, tagging and the saved evaluator."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from eval_fakes import procedural_shards
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

import mgpt.train.app  # noqa: F401  (registers the structured base config)
from mgpt.data.records import Caption, MotionRecord
from mgpt.data.shards import ShardBuildOptions, build_motion_shards
from mgpt.eval.metrics import RPrecision
from mgpt.eval.protocol_data import draw_samples, load_split
from mgpt.evaluator.checkpoint import EVALUATOR_FILE, TAGGER_FILE, load_evaluator
from mgpt.evaluator.default_tagger import default_tagger
from mgpt.evaluator.embedding import Embedder
from mgpt.stages import evaluator as stage
from mgpt.train.run import run

CONF = Path(__file__).resolve().parents[1] / "mgpt" / "conf"
STEPS = 300
CHANCE_TOP3 = 3 / 32


def _cfg(shards: Path, *overrides: str):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            config_name="config",
            overrides=[
                "stage=evaluator",
                "trainer=cpu",
                "model/evaluator=tiny",
                f"data.shards={shards}",
                "data.batch_size=32",
                "data.num_workers=0",
                "trainer.log_every_steps=10",
                "trainer.enable_progress_bar=false",
                "optim.warmup_steps=0",
                "optim.lr=5e-3",
                "model.evaluator.dropout=0.0",
                *overrides,
            ],
        )
    GlobalHydra.instance().clear()
    return cfg


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    return procedural_shards(tmp_path_factory.mktemp("shards"), 600, splits=(0.7, 0.1, 0.2))


@pytest.fixture(scope="module")
def trained(shards, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("evaluator_run")
    summary = run(
        _cfg(
            shards,
            f"trainer.max_steps={STEPS}",
            f"trainer.val_every_steps={STEPS}",
            f"trainer.checkpoint_every_steps={STEPS}",
        ),
        run_dir=run_dir,
    )
    assert summary["steps"] == STEPS
    return run_dir


def _test_top3(evaluator, shards: Path) -> float:
    entries, _ = load_split(shards, "test")
    samples = draw_samples(entries, seed=0, replication=0)
    embedder = Embedder(evaluator)
    text = embedder.captions([s.tokens for s in samples])
    motion = embedder.motions([s.features for s in samples])
    metric = RPrecision(group_size=32, seed=0)
    metric.update(text, motion)
    return float(metric.compute()[2])


def test_trained_evaluator_separates_matched_pairs_on_held_out_motions(trained, shards):
    metrics = json.loads((trained / "metrics.json").read_text())["metrics"]
    for name in ("val/r_precision_top1", "val/r_precision_top2", "val/r_precision_top3", "val/mm_dist"):
        assert name in metrics
    evaluator = load_evaluator(trained)
    top3 = _test_top3(evaluator, shards)
    print(f"test R-Precision top-3 after {STEPS} steps: {top3:.3f} (chance {CHANCE_TOP3:.3f})")
    assert top3 > 4 * CHANCE_TOP3
    # The same architecture untrained ranks at chance level: the separation is learned.
    untrained = load_evaluator(trained)
    torch.manual_seed(0)
    for p in untrained.model.parameters():
        torch.nn.init.normal_(p, std=0.1)
    assert _test_top3(untrained, shards) < top3 - 0.1


def test_saved_evaluator_carries_shard_stats_words_and_tagger(trained, shards):
    from mgpt.data.loader import ShardSet

    exported = load_evaluator(trained / "evaluator")
    checkpoint = trained / "checkpoints" / f"step-{STEPS:08d}"
    assert (checkpoint / EVALUATOR_FILE).is_file() and (checkpoint / TAGGER_FILE).is_file()
    from_checkpoint = load_evaluator(checkpoint)
    stats = ShardSet(shards).normalizer()
    assert (exported.normalizer.mean == stats.mean).all() and (exported.normalizer.std == stats.std).all()
    assert (trained / "evaluator" / "Mean.npy").is_file()
    assert exported.vocab.words == from_checkpoint.vocab.words and "kick" in exported.vocab.index
    assert exported.tagger is not None and exported.tagger.tag("a man kicks")[-1] == "kick/VERB"
    for a, b in zip(exported.model.state_dict().values(), from_checkpoint.model.state_dict().values()):
        assert torch.equal(a, b)


def test_word_vectors_from_the_glove_folder_are_frozen(shards, shared_data):
    task, data = stage.build(_cfg(shards, f"model.evaluator.word_vectors={shared_data / 'glove_vocab'}"))
    weight = task.model.word_embedding.weight
    assert tuple(weight.shape) == (4199, 50) and not weight.requires_grad
    assert task.model.cfg.word_dim == 50
    batch = next(iter(data.val_dataloader()))
    assert int(batch["word_ids"][0, 0]) == task.vocab.index["sos"]


def _records(n: int, tokens: bool) -> list[MotionRecord]:
    from mgpt.data.procedural import ProceduralConfig, iter_records

    out = []
    for i, rec in enumerate(iter_records(ProceduralConfig(num_motions=n, seed=1))):
        if not tokens or i % 2:
            rec.captions = [Caption(c.text, [], c.start, c.end) for c in rec.captions]
        out.append(rec)
    return out


def test_captions_without_tokens_are_tagged_by_a_fitted_or_the_shipped_tagger(tmp_path):
    mixed = tmp_path / "mixed"
    build_motion_shards(_records(60, tokens=True), mixed, ShardBuildOptions(), source={"kind": "t"}, command=["t"])
    task, data = stage.build(_cfg(mixed))
    assert task.tagger is not None
    captions = data.collate_fn.captions
    tokens = captions.tokens("a person walks to the left", [])
    assert tokens == task.tagger.tag("a person walks to the left") and tokens[1] == "person/NOUN"
    assert captions.tokens("ignored text", ["given/VERB"]) == ["given/VERB"]  # dataset tokens win
    batch = next(iter(data.train_dataloader()))
    assert batch["word_ids"].shape[0] == 32 and int(batch["text_lengths"].min()) > 2

    bare = tmp_path / "bare"
    build_motion_shards(_records(60, tokens=False), bare, ShardBuildOptions(), source={"kind": "t"}, command=["t"])
    task, data = stage.build(_cfg(bare))  # no caption has tokens: nothing to fit, the shipped tagger
    assert task.tagger is default_tagger()
    assert data.collate_fn.captions.tokens("a person walks to the left", [])[:5] == [
        "a/DET",
        "person/NOUN",
        "walk/VERB",
        "to/ADP",
        "the/DET",
    ]
