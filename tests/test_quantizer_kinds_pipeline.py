"""Each quantizer kind end to end at tiny size, through the real stages and verbs: tokenizer
training -> token shards -> LM pre-training -> bundle -> `mgpt generate`. Nothing downstream of
the tokenizer knows the kind: the codes are integers in [0, codebook_size) either way."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from vq_testing import QUIET, SMALL_VQ, procedural_shards

import mgpt.train.app  # noqa: F401  (registers the structured base config)
from data_pipelines.build_token_shards import main as build_token_shards_main
from mgpt.bundle.consolidate import export_checkpoints
from mgpt.checkpoint.folders import latest_checkpoint
from mgpt.cli import main as mgpt_main
from mgpt.data.token_shards import TokenShardSet
from mgpt.train.app import CONF_DIR
from mgpt.train.run import run

# SMALL_VQ has 64 codes; each kind at the same vocabulary.
KINDS = {
    "ema": [],
    "fsq": ["model.vq.quantizer=fsq", "model.vq.fsq_levels=[4,4,4]"],
    "rvq": ["model.vq.quantizer=rvq", "model.vq.rvq_codebook_sizes=[8,8]"],
}
QUIET_RUN = [*QUIET, "trainer.limit_val_batches=1", "trainer.log_every_steps=2"]
LM = [
    "model/lm=tiny",
    "model.lm.text_vocab_size=200",
    "model.lm.dropout_rate=0.0",
    "data.batch_size=8",
    "optim.warmup_steps=1",
]


def _compose(*overrides: str):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[*QUIET_RUN, *overrides])
    GlobalHydra.instance().clear()
    return cfg


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return procedural_shards(tmp_path_factory.mktemp("kinds"), num_motions=24)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_every_kind_serves_generate_through_token_shards_and_the_lm(kind, shards, tmp_path, capsys):
    run(
        _compose(
            "stage=vqvae",
            f"data.shards={shards}",
            *SMALL_VQ,
            *KINDS[kind],
            "data.batch_size=8",
            "optim.warmup_steps=1",
            "trainer.max_steps=3",
            "trainer.val_every_steps=3",
        ),
        run_dir=tmp_path / "vq",
    )
    description = json.loads((latest_checkpoint(tmp_path / "vq" / "checkpoints") / "tokenizer.json").read_text())
    assert description["vq"]["quantizer"] == kind
    assert (
        build_token_shards_main(
            [
                "--motion-shards",
                str(shards),
                "--tokenizer",
                str(tmp_path / "vq"),
                "--out",
                str(tmp_path / "tokens"),
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    tokens = TokenShardSet(tmp_path / "tokens")
    assert tokens.manifest["tokenizer"]["codebook_size"] == 64
    run(
        _compose(
            "stage=pretrain",
            f"data.shards={tmp_path / 'tokens'}",
            *LM,
            "trainer.max_steps=2",
            "trainer.val_every_steps=2",
        ),
        run_dir=tmp_path / "lm",
    )
    bundle = export_checkpoints(
        latest_checkpoint(tmp_path / "lm" / "checkpoints"),
        tmp_path / "bundle",
        vq_checkpoint=latest_checkpoint(tmp_path / "vq" / "checkpoints"),
    )
    capsys.readouterr()
    out_file = tmp_path / "walk.npy"
    code = mgpt_main(
        [
            "generate",
            "a person walks forward",
            "--seconds",
            "2",
            "--seed",
            "1",
            "--model",
            str(bundle),
            "-o",
            str(out_file),
        ]
    )
    assert code == 0, capsys.readouterr().err
    motion = np.load(out_file)
    assert motion.shape == (40, 263) and np.isfinite(motion).all()
    assert mgpt_main(["info", "--model", str(bundle)]) == 0
    assert f"{kind} quantizer: 64 codes" in capsys.readouterr().out
