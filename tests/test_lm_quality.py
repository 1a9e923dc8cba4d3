"""Quality of the whole text-motion pipeline at tiny size: procedural motions -> motion shards ->
tokenizer -> token shards -> LM pre-training -> instruction tuning -> bundle, all through the
real stages (`mgpt.train.run.run` with the shipped Hydra configs). The trained bundle must
answer text-to-motion with the right action family and caption motions with the right action
word well above chance, for trained and held-out instruction phrasings alike.

Family of a generated motion: a nearest-centroid classifier on per-clip feature mean/std, fitted
on the real train motions (it labels real test motions almost perfectly, which is asserted).
An untrained LM scores at chance on every check here (t2m collapses to one motion, captions
name one action or none).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from vq_testing import QUIET, SMALL_VQ, procedural_shards

import mgpt.train.app  # noqa: F401  (registers the structured base config)
from data_pipelines.build_token_shards import main as build_token_shards_main
from mgpt.bundle.consolidate import export_checkpoints
from mgpt.bundle.pipeline import MotionGPT
from mgpt.checkpoint.folders import latest_checkpoint
from mgpt.lm.config import DecodingConfig
from mgpt.lm.generate import GenerationRequest
from mgpt.lm.templates import task_names, template_ids
from mgpt.train.app import CONF_DIR
from mgpt.train.run import run

pytestmark = pytest.mark.slow

# Six families whose captions name them with words no other of the six uses (the generator's
# phrasings of each, see mgpt/data/procedural/captions.py).
FAMILY_WORDS = {
    "walk": r"walk|stroll|hurr|steps|moves|moving",
    "jump": r"jump|leap|hop",
    "wave": r"wav",
    "squat": r"squat",
    "punch": r"punch|jab",
    "clap": r"clap|applau",
}
NUM_MOTIONS = 240
FPS = 20.0
# The instruction stage trains the three tasks under test only: a tiny LM learns them in a few
# hundred steps, where the full 15-task mix leaves each too few.
TRAINED_TASKS = ("t2m", "t2m_seconds", "m2t")
TASK_WEIGHTS = "{" + ",".join(f"{t}:{int(t in TRAINED_TASKS)}" for t in task_names()) + "}"
QUIET_RUN = [*QUIET, "trainer.limit_val_batches=1", "trainer.log_every_steps=50"]
LM = [
    "model/lm=tiny",
    "model.lm.text_vocab_size=300",
    "model.lm.dropout_rate=0.0",
    "data.batch_size=16",
    "optim.lr=3e-3",
    "optim.warmup_steps=20",
]
PRETRAIN_STEPS, INSTRUCT_STEPS = 100, 400
# Greedy decoding of a barely trained LM falls into the motion every family starts with; beams keep
# the continuations the caption makes likely.
DECODING = DecodingConfig(mode="beam", num_beams=4)


def _compose(*overrides: str):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[*QUIET_RUN, *overrides])
    GlobalHydra.instance().clear()
    return cfg


def _clip_stats(normalized: np.ndarray) -> np.ndarray:
    return np.concatenate([normalized.mean(0), normalized.std(0)])


class FamilyClassifier:
    """Nearest centroid of per-clip feature mean/std (normalised features)."""

    def __init__(self, motions: list[dict], mean: np.ndarray, std: np.ndarray):
        self.mean, self.std = mean, std
        self.families = sorted({m["family"] for m in motions})
        self.centroids = np.stack(
            [np.mean([self._stats(m["features"]) for m in motions if m["family"] == f], 0) for f in self.families]
        )

    def _stats(self, features: np.ndarray) -> np.ndarray:
        return _clip_stats((features - self.mean) / self.std)

    def __call__(self, features: np.ndarray | None) -> str | None:
        if features is None or len(features) < 2:
            return None
        return self.families[int(np.argmin(((self.centroids - self._stats(features)) ** 2).sum(1)))]


def caption_family(text: str) -> str | None:
    """The family whose word comes first in a caption (None when it names none)."""
    hits = [(m.start(), family) for family, pattern in FAMILY_WORDS.items() if (m := re.search(pattern, text))]
    return min(hits)[1] if hits else None


def _read_motions(raw: Path) -> list[dict]:
    motions = []
    for line in (raw / "procedural_meta.jsonl").read_text().splitlines():
        meta = json.loads(line)
        captions = [row.split("#")[0] for row in (raw / "texts" / f"{meta['id']}.txt").read_text().splitlines()]
        motions.append(
            {**meta, "features": np.load(raw / "new_joint_vecs" / f"{meta['id']}.npy"), "captions": captions}
        )
    return motions


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """(bundle, classifier, test motions) after the whole tiny pipeline."""
    root = tmp_path_factory.mktemp("quality")
    shards = procedural_shards(root, NUM_MOTIONS, composite_fraction=0.0, families=list(FAMILY_WORDS))
    run(
        _compose(
            "stage=vqvae",
            f"data.shards={shards}",
            *SMALL_VQ,
            "data.batch_size=16",
            "optim.lr=3e-3",
            "optim.warmup_steps=10",
            "trainer.max_steps=100",
            "trainer.val_every_steps=100",
        ),
        run_dir=root / "vq",
    )
    assert (
        build_token_shards_main(
            [
                "--motion-shards",
                str(shards),
                "--tokenizer",
                str(root / "vq"),
                "--out",
                str(root / "tokens"),
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    lm = [f"data.shards={root / 'tokens'}", *LM]
    run(
        _compose(
            "stage=pretrain", *lm, f"trainer.max_steps={PRETRAIN_STEPS}", f"trainer.val_every_steps={PRETRAIN_STEPS}"
        ),
        run_dir=root / "pretrain",
    )
    run(
        _compose(
            "stage=instruct",
            *lm,
            f"init_from={latest_checkpoint(root / 'pretrain' / 'checkpoints')}",
            f"+instruct.task_weights={TASK_WEIGHTS}",
            f"trainer.max_steps={INSTRUCT_STEPS}",
            f"trainer.val_every_steps={INSTRUCT_STEPS}",
        ),
        run_dir=root / "instruct",
    )
    bundle = export_checkpoints(
        latest_checkpoint(root / "instruct" / "checkpoints"),
        root / "bundle",
        vq_checkpoint=latest_checkpoint(root / "vq" / "checkpoints"),
    )
    motions = _read_motions(root / "raw")
    classifier = FamilyClassifier(
        [m for m in motions if m["split"] == "train"],
        np.load(root / "raw" / "Mean.npy"),
        np.load(root / "raw" / "Std.npy"),
    )
    test = _balanced([m for m in motions if m["split"] == "test"])
    return MotionGPT.from_pretrained(bundle, device="cpu"), classifier, test


def _balanced(motions: list[dict]) -> list[dict]:
    """As many test motions of every family (the first ones), so that a model ignoring its input
    scores 1 / number of families."""
    by_family = {f: [m for m in motions if m["family"] == f] for f in FAMILY_WORDS}
    per_family = min(len(group) for group in by_family.values())
    assert per_family >= 3, {f: len(group) for f, group in by_family.items()}
    return [m for group in by_family.values() for m in group[:per_family]]


def _template(task: str, kind: str | None, split: str, i: int) -> int:
    """The i-th phrasing (cycling over the first six) of the split that makes this kind of length request."""
    ids = template_ids(task, kind, split)[:6]
    return ids[i % len(ids)]


def _t2m_accuracy(model: MotionGPT, classifier: FamilyClassifier, test: list[dict], split: str) -> float:
    # Template ids cycle over the first phrasings of the split; lengths are the true ones, stated exactly.
    requests = []
    for i, m in enumerate(test):
        task, kind = ("t2m_seconds", "exact") if i % 2 else ("t2m", None)
        requests.append(
            GenerationRequest(
                task,
                caption=m["captions"][i % len(m["captions"])],
                num_frames=m["frames"],
                fps=FPS,
                template_id=_template(task, kind, split, i),
                split=split,
            )
        )
    results = model.generator.generate(requests, DECODING)
    return float(np.mean([classifier(r.features) == m["family"] for r, m in zip(results, test)]))


def _m2t_accuracy(model: MotionGPT, test: list[dict], split: str) -> float:
    requests = [
        GenerationRequest(
            "m2t",
            codes=model.encode_motion(m["features"]),
            num_frames=m["frames"],
            fps=FPS,
            template_id=_template("m2t", None, split, i),
            split=split,
        )
        for i, m in enumerate(test)
    ]
    results = model.generator.generate(requests, DECODING)
    return float(np.mean([caption_family(r.text) == m["family"] for r, m in zip(results, test)]))


def test_the_family_classifier_labels_real_motions(trained):
    _, classifier, test = trained
    assert np.mean([classifier(m["features"]) == m["family"] for m in test]) >= 0.9
    assert np.mean([caption_family(m["captions"][0]) == m["family"] for m in test]) >= 0.9


def test_text_to_motion_gives_the_described_family(trained):
    model, classifier, test = trained
    chance = 1 / len(FAMILY_WORDS)
    seen = _t2m_accuracy(model, classifier, test, "train")
    heldout = _t2m_accuracy(model, classifier, test, "heldout")
    print(f"t2m family accuracy: trained phrasings {seen:.2f}, held-out {heldout:.2f}, chance {chance:.2f}")
    assert seen >= 3 * chance
    assert heldout >= min(seen - 0.15, 2 * chance)


def test_captions_name_the_action_of_the_motion(trained):
    model, _, test = trained
    chance = 1 / len(FAMILY_WORDS)
    seen = _m2t_accuracy(model, test, "train")
    heldout = _m2t_accuracy(model, test, "heldout")
    print(f"m2t family-word accuracy: trained phrasings {seen:.2f}, held-out {heldout:.2f}, chance {chance:.2f}")
    assert seen >= 2 * chance
    assert heldout >= min(seen - 0.15, 2 * chance)
