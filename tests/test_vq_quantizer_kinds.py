"""The three quantizer kinds (ema | fsq | rvq) behind one tokenizer interface: their invariants,
DDP-synced residual layers and resume of every layer's state."""

from __future__ import annotations

import math
import os

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from dist_testing import free_port

from mgpt.conf import preset_names, preset_values
from mgpt.vq.config import vq_config_from_preset
from mgpt.vq.errors import VQConfigError
from mgpt.vq.fsq import FiniteScalarQuantizer
from mgpt.vq.model import MotionVQVAE
from mgpt.vq.quantizer import EMAVectorQuantizer
from mgpt.vq.rvq import ResidualVectorQuantizer

# Tiny architecture with each kind at a small vocabulary: 64 codes.
KIND_SETTINGS = {
    "ema": {"quantizer": "ema", "codebook_size": 64},
    "fsq": {"quantizer": "fsq", "codebook_size": 64, "fsq_levels": [4, 4, 4]},
    "rvq": {"quantizer": "rvq", "codebook_size": 64, "rvq_codebook_sizes": [8, 8]},
}


def _tiny(kind: str, **overrides) -> MotionVQVAE:
    cfg = vq_config_from_preset(
        "tiny", width=32, depth=1, code_dim=16, feature_dim=263, **{**KIND_SETTINGS[kind], **overrides}
    )
    return MotionVQVAE(cfg)


def _train_steps(model: MotionVQVAE, steps: int, seed: int = 0) -> None:
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.01)
    model.train()
    for _ in range(steps):
        _, out = model(torch.randn(4, 24, 263, generator=generator))
        optimizer.zero_grad()
        out["loss"].backward()
        optimizer.step()


@pytest.mark.parametrize("kind", sorted(KIND_SETTINGS))
def test_decode_of_encode_is_the_quantised_forward(kind):
    torch.manual_seed(0)
    model = _tiny(kind)
    _train_steps(model, 3)
    model.eval()
    features = torch.randn(3, 32, 263)
    lengths = torch.tensor([32, 20, 9])
    mask = torch.arange(32)[None, :] < lengths[:, None]
    recon, out = model(features, mask)
    codes, code_lengths = model.encode(features, lengths)
    assert torch.equal(codes, out["indices"]) and torch.equal(code_lengths, out["code_lengths"])
    valid = codes[codes >= 0]
    assert int(valid.min()) >= 0 and int(valid.max()) < model.codebook_size
    decoded = model.decode(codes, code_lengths)
    # The forward's straight-through sum (x + (q - x)) can differ from q in the last bit.
    torch.testing.assert_close(decoded, recon, atol=1e-5, rtol=1e-5)


def test_fsq_codes_and_grid_vectors_round_trip():
    quantizer = FiniteScalarQuantizer([8, 5, 5, 5], code_dim=4)
    codes = torch.arange(quantizer.codebook_size)
    grid = quantizer.codes_to_grid(codes)
    assert quantizer.codebook_size == 1000 and grid.shape == (1000, 4)
    # Every grid point once: levels - L//2 .. L - 1 - L//2 per dimension.
    assert len({tuple(g) for g in grid.tolist()}) == 1000
    assert grid.min(0).values.tolist() == [-4, -2, -2, -2] and grid.max(0).values.tolist() == [3, 2, 2, 2]
    assert torch.equal(quantizer.grid_to_codes(grid), codes)


def test_fsq_reaches_every_level_and_its_gradient_passes_the_rounding():
    torch.manual_seed(0)
    quantizer = FiniteScalarQuantizer([8, 5, 3], code_dim=3)
    with torch.no_grad():  # identity projection: each latent scalar drives one grid dimension
        quantizer.project_in.weight.copy_(torch.eye(3))
        quantizer.project_in.bias.zero_()
    sweep = torch.linspace(-6.0, 6.0, 400)[:, None].expand(400, 3).contiguous()
    grid = quantizer.codes_to_grid(quantizer.nearest_codes(sweep))
    for dim, levels in enumerate([8, 5, 3]):
        assert grid[:, dim].unique().numel() == levels
    latents = torch.randn(16, 3, requires_grad=True)
    out = quantizer(latents)
    out.quantized.sum().backward()
    assert latents.grad is not None and bool((latents.grad != 0).any())
    assert out.active_codes.item() == 120 and out.reset_codes.item() == 0


def test_rvq_with_one_layer_is_the_ema_quantizer():
    kwargs = {"decay": 0.9, "dead_code_threshold": 1.0}
    torch.manual_seed(0)
    ema = EMAVectorQuantizer(16, 8, **kwargs).train()
    torch.manual_seed(0)
    rvq = ResidualVectorQuantizer([16], 8, dropout=0.5, **kwargs).train()
    generator = torch.Generator().manual_seed(1)
    for step in range(6):
        latents = torch.randn(40, 8, generator=generator) * (1 + step)
        valid = torch.arange(40) < 40 - step
        torch.manual_seed(100 + step)
        a = ema(latents, valid)
        torch.manual_seed(100 + step)
        b = rvq(latents, valid)
        assert torch.equal(a.indices, b.indices) and torch.equal(a.quantized, b.quantized)
        assert torch.equal(a.commit_loss, b.commit_loss) and torch.equal(a.reset_codes, b.reset_codes)
    for key, value in ema.state_dict().items():
        assert torch.equal(value, rvq.state_dict()[f"layers.0.{key}"]), key


def test_rvq_joint_codes_split_into_layer_codes_and_back():
    rvq = ResidualVectorQuantizer([4, 3, 5], 2)
    codes = torch.arange(60)
    layers = rvq.split(codes)
    assert [int(t.max()) for t in layers] == [3, 2, 4]
    assert torch.equal(rvq.join(layers), codes)


def test_rvq_dropout_updates_only_the_layers_it_uses():
    torch.manual_seed(0)
    rvq = ResidualVectorQuantizer([8, 8, 8], 4, dropout=1.0).train()
    latents = torch.randn(64, 4)
    rvq(latents)  # seeds every layer (no dropout before that)
    assert rvq.is_initialised
    before = {k: v.clone() for k, v in rvq.state_dict().items()}
    out = rvq(torch.randn(64, 4))
    changed = {int(k.split(".")[1]) for k, v in rvq.state_dict().items() if not torch.equal(v, before[k])}
    # dropout=1: one or two of the three layers, always the first ones
    assert changed in ({0}, {0, 1})
    # reported codes are whole codes (every layer), the decoder input uses the first layers only
    assert int(out.indices.max()) < 512
    used = len(changed)
    layer_codes = rvq.split(out.indices)
    partial = sum(rvq.layers[i].lookup(layer_codes[i]) for i in range(used))
    assert not torch.allclose(partial, rvq.lookup(out.indices))
    rvq.eval()
    evaluated = rvq(latents)
    torch.testing.assert_close(evaluated.quantized, rvq.lookup(evaluated.indices), atol=1e-5, rtol=1e-5)


def test_mismatched_vocabulary_and_unknown_kind_raise_readable_errors():
    with pytest.raises(VQConfigError, match=r"must equal the product of fsq_levels \[8, 5, 5, 5\] = 1000"):
        vq_config_from_preset("tiny", quantizer="fsq", codebook_size=1024, fsq_levels=[8, 5, 5, 5])
    with pytest.raises(VQConfigError, match="rvq_codebook_sizes"):
        vq_config_from_preset("tiny", quantizer="rvq", codebook_size=128, rvq_codebook_sizes=[32, 16])
    with pytest.raises(VQConfigError, match="quantizer='pq'"):
        vq_config_from_preset("tiny", quantizer="pq")
    with pytest.raises(VQConfigError, match="fsq_levels"):
        vq_config_from_preset("tiny", quantizer="fsq", codebook_size=1, fsq_levels=[1])


def test_code_presets_build():
    presets = {name: preset_values("model/codes", name) for name in preset_names("model/codes")}
    for name, values in presets.items():
        cfg = vq_config_from_preset("tiny", **values)
        model = MotionVQVAE(cfg)
        assert model.quantizer.codebook_size == cfg.codebook_size, name
    sizes = {name: values["codebook_size"] for name, values in presets.items()}
    assert all(math.isclose(sizes[f"{k}-512"], 512) for k in ("ema", "fsq", "rvq"))
    assert all(abs(sizes[f"{k}-1024"] - 1024) <= 24 for k in ("ema", "fsq", "rvq"))


def test_hydra_picks_the_codes_preset_on_top_of_the_architecture():
    from hydra import compose, initialize_config_dir

    from mgpt.train.app import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["model/codes=fsq-1024"])
        plain = compose(config_name="config")
    assert cfg.model.vq.quantizer == "fsq" and list(cfg.model.vq.fsq_levels) == [8, 5, 5, 5]
    assert cfg.model.vq.width == plain.model.vq.width and plain.model.vq.quantizer == "ema"
    model = MotionVQVAE(cfg.model.vq)
    assert isinstance(model.quantizer, FiniteScalarQuantizer) and model.cfg.fsq_levels == [8, 5, 5, 5]


@pytest.mark.parametrize("kind", ["rvq", "fsq"])
def test_resume_restores_every_layer_and_continues_identically(kind, tmp_path):
    torch.manual_seed(0)
    model = _tiny(kind)
    _train_steps(model, 3)
    path = tmp_path / "vq.pt"
    torch.save(model.state_dict(), path)
    torch.manual_seed(7)  # different initial weights and placeholder codebooks
    resumed = _tiny(kind)
    resumed.load_state_dict(torch.load(path, weights_only=True))
    assert resumed.quantizer.is_initialised
    for key, value in model.state_dict().items():
        assert torch.equal(value, resumed.state_dict()[key]), key
    if kind == "rvq":
        assert {k for k in model.state_dict() if k.startswith("quantizer.layers.1.")} >= {
            "quantizer.layers.1.codebook",
            "quantizer.layers.1.ema_cluster_size",
            "quantizer.layers.1.ema_embed_sum",
            "quantizer.layers.1.initialised",
        }
    for m in (model, resumed):
        torch.manual_seed(11)  # the dropout and reset draws
        _train_steps(m, 2, seed=5)
    for key, value in model.state_dict().items():
        assert torch.equal(value, resumed.state_dict()[key]), key


# --- 2-rank DDP on CPU (gloo): the residual layers stay bitwise identical -------------------


def _ddp_worker(rank: int, world_size: int, port: int, steps: int, out_dir: str) -> None:
    os.environ["MASTER_ADDR"] = "127.0.0.1"
    os.environ["MASTER_PORT"] = str(port)
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=world_size)
    try:
        torch.manual_seed(0)
        model = _tiny("rvq", rvq_dropout=0.5)
        torch.manual_seed(100 + rank)  # different data, dropout and reset draws on each rank
        resets = 0
        for _ in range(steps):
            _, out = model(torch.randn(4, 16, 263) * (1.0 + rank))
            model.zero_grad()
            out["loss"].backward()
            # Gradient averaging by hand (see tests/test_vq_quantizer.py): buffers are never
            # synced here, so equal layers can only come from the quantizer's collectives.
            with torch.no_grad():
                for param in model.parameters():
                    dist.all_reduce(param.grad)
                    param -= 0.01 * param.grad / world_size
            resets += int(out["reset_codes"])
        state = dict(model.quantizer.state_dict())
        state["resets"] = torch.tensor(resets)
        torch.save(state, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


@pytest.mark.timeout(120)
def test_ddp_two_ranks_keep_every_residual_layer_identical(tmp_path):
    mp.start_processes(_ddp_worker, args=(2, free_port(), 6, str(tmp_path)), nprocs=2, join=True, start_method="fork")
    rank0, rank1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2))
    assert rank0["resets"].item() > 0
    for layer in range(2):
        assert bool(rank0[f"layers.{layer}.initialised"])
        for key in ("codebook", "ema_cluster_size", "ema_embed_sum"):
            name = f"layers.{layer}.{key}"
            assert torch.equal(rank0[name], rank1[name]), name
