"""The paper's start: a pretrained Flan-T5 folder, extended with the motion vocabulary, through the
real stages. A tiny Flan-architecture T5 (gated-GELU, untied output layer, embedding rows padded
past its tokenizer as Flan-T5's 32,128 are past 32,100) and its SentencePiece tokenizer are
written here with save_pretrained; pre-training and instruction tuning start from that folder,
the run is exported and served."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from bundle_testing import random_features, tiny_normalizer, tiny_vq, write_vq_run
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from lm_stage_fakes import ACTIONS, CODEBOOK, tiny_token_set
from lm_testing import template_texts

import mgpt.train.app  # noqa: F401  (registers the structured base config)
from mgpt.bundle.consolidate import export_checkpoints
from mgpt.bundle.pipeline import MotionGPT
from mgpt.checkpoint.folders import latest_checkpoint
from mgpt.lm.config import LMConfig
from mgpt.lm.model import LMBuildError, build_model, new_model
from mgpt.lm.text_tokenizer import train_sentencepiece_tokenizer
from mgpt.lm.vocab import MotionVocab
from mgpt.train.app import CONF_DIR
from mgpt.train.run import run

PADDING_ROWS = 28  # embedding rows past the tokenizer, as in Flan-T5
PROMPTS = [
    "Translate to German: a person walks forward",
    "What is the capital of France?",
    "Summarize: someone jumps twice and waves the right hand",
    "a person sits down",
]
QUIET = [
    "trainer=cpu",
    "trainer.enable_progress_bar=false",
    "data.num_workers=0",
    "trainer.log_every_steps=1",
    "trainer.checkpoint_every_steps=0",
    "optim.warmup_steps=0",
    "trainer.limit_val_batches=1",
]


@pytest.fixture(scope="module")
def flan(tmp_path_factory):
    """(folder, its tokenizer, the model as saved)."""
    folder = tmp_path_factory.mktemp("flan-t5-tiny")
    captions = [f"a person {a}" for a in ACTIONS] + PROMPTS
    tokenizer = train_sentencepiece_tokenizer(captions + template_texts(), vocab_size=300)
    torch.manual_seed(0)
    model = new_model("flan-t5-tiny", len(tokenizer) + PADDING_ROWS).eval()
    model.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    return folder, tokenizer, model


def _greedy(model, ids, **extra):
    return model.generate(ids, do_sample=False, num_beams=1, max_new_tokens=12, **extra)[0].tolist()


def test_extension_keeps_every_text_id_and_the_text_answers(flan):
    folder, tokenizer, original = flan
    vocab = MotionVocab.from_pretrained_t5(folder, CODEBOOK)
    text_ids = len(tokenizer)
    # T5's own sentinels are reused: only the codes and the three motion tokens are new.
    assert len(vocab) == text_ids + CODEBOOK + 3 and vocab.motion_offset == text_ids
    assert vocab.sentinel_ids == tokenizer.convert_tokens_to_ids([f"<extra_id_{i}>" for i in range(100)])
    for i in range(text_ids):
        assert vocab.tokenizer.convert_ids_to_tokens(i) == tokenizer.convert_ids_to_tokens(i), i
        assert vocab.tokenizer.decode([i]) == tokenizer.decode([i]), i
    extended = build_model(LMConfig(preset="flan-t5-tiny", pretrained=str(folder)), vocab).eval()
    assert extended.lm_head.weight is not extended.shared.weight
    assert torch.equal(extended.lm_head.weight[:text_ids], original.lm_head.weight[:text_ids])
    assert torch.equal(extended.shared.weight[:text_ids], original.shared.weight[:text_ids])
    # The original model's answer among its text ids (its padding rows are no tokens) is the
    # extended model's unconstrained answer: no new output row wins the argmax.
    padding = list(range(text_ids, original.config.vocab_size))
    answers = []
    for prompt in PROMPTS:
        ids = tokenizer(prompt, return_tensors="pt").input_ids
        answer = _greedy(original, ids, suppress_tokens=padding)
        assert _greedy(extended, ids) == answer, prompt
        answers.append(answer)
    assert len({t for a in answers for t in a}) > 4  # the answers are not one repeated token


@pytest.fixture(scope="module")
def pipeline(flan, tmp_path_factory):
    """pretrain -> instruct -> export from the Flan folder: (root, bundle folder)."""
    folder = flan[0]
    root = tmp_path_factory.mktemp("flan-pipeline")
    tokens = tiny_token_set(root / "tokens", train=8, val=3)
    vq_run = write_vq_run(root, tiny_vq(codebook_size=CODEBOOK), tiny_normalizer())
    common = [*QUIET, "model/lm=flan-t5-tiny", f"data.shards={tokens}", "data.batch_size=4", "optim.lr=1e-3"]
    run(
        _compose(
            "stage=pretrain",
            *common,
            f"model.lm.pretrained={folder}",
            "trainer.max_steps=3",
            "trainer.val_every_steps=3",
        ),
        run_dir=root / "pretrain",
    )
    run(
        _compose(
            "stage=instruct",
            *common,
            f"init_from={root / 'pretrain'}",
            f"tokenizer_ckpt={vq_run}",
            "trainer.max_steps=3",
            "trainer.val_every_steps=3",
        ),
        run_dir=root / "instruct",
    )
    bundle = export_checkpoints(latest_checkpoint(root / "instruct" / "checkpoints"), root / "bundle")
    return root, bundle


def _compose(*overrides: str):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    GlobalHydra.instance().clear()
    return cfg


def test_the_stages_record_their_start(flan, pipeline):
    root, _ = pipeline
    pretrain = json.loads((root / "pretrain" / "run.json").read_text())
    assert pretrain["lm_start"] == "pretrained" and pretrain["folder"] == str(Path(flan[0]).resolve())
    instruct = json.loads((root / "instruct" / "run.json").read_text())
    assert instruct["lm_start"] == "init_from" and instruct["init_from"] == str(root / "pretrain")
    assert instruct["batching"] == {"global_batch": 4, "world_size": 1, "micro_batch": 4, "accumulate": 1}


def test_the_exported_model_serves_from_the_flan_start(flan, pipeline):
    _, tokenizer, original = flan
    model = MotionGPT.from_pretrained(pipeline[1], device="cpu")
    assert model.spec.lm.preset == "flan-t5-tiny" and model.lm.config.is_gated_act
    assert model.lm.lm_head.weight is not model.lm.shared.weight  # still untied after training and export
    assert len(model.vocab) == len(tokenizer) + CODEBOOK + 3
    assert model.vocab.tokenizer.convert_ids_to_tokens(list(range(len(tokenizer)))) == tokenizer.convert_ids_to_tokens(
        list(range(len(tokenizer)))
    )
    motion = model.generate("a person walks forward", seconds=2.0, seed=0)[0]
    assert motion.issues == [] and len(motion.codes) == 10 and motion.joints.shape == (40, 22, 3)
    caption = model.caption(random_features(40))
    assert caption.issues == [] and len(caption.codes) == 0 and caption.text
    assert not torch.equal(model.lm.lm_head.weight[: len(tokenizer)], original.lm_head.weight[: len(tokenizer)])


def test_a_paper_size_stage_without_a_pretrained_folder_refuses(tmp_path):
    tokens = tiny_token_set(tmp_path / "tokens", train=4, val=2)
    cfg = _compose("stage=pretrain", "recipe=paper-small", *QUIET, f"data.shards={tokens}")
    with pytest.raises(LMBuildError, match="model.lm.pretrained=none") as err:
        run(cfg, run_dir=tmp_path / "run")
    assert "\n" not in str(err.value)
    # The command says it in one line and exits with 2 (a user error, no traceback).
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "mgpt.train.app",
            "stage=pretrain",
            "recipe=paper-base",
            *QUIET,
            f"data.shards={tokens}",
            f"hydra.run.dir={tmp_path / 'cli'}",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr[-2000:]
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("mgpt-train: error: model.lm.preset=flan-t5-base starts from pretrained weights")
    assert "Traceback" not in done.stderr
    assert "batch: data.batch_size=16 (per device) -> global batch 16 = 16 per device x 1 device(s)" in done.stdout


def test_random_weights_when_asked_for_explicitly(tmp_path):
    cfg = LMConfig(preset="flan-t5-tiny", pretrained="none")
    vocab = MotionVocab.train([f"a person {a}" for a in ACTIONS], CODEBOOK, text_vocab_size=100)
    model = build_model(cfg, vocab)
    assert model.config.vocab_size == len(vocab) and model.lm_head.weight is not model.shared.weight
    assert np.isfinite(model.lm_head.weight.detach().numpy()).all()
