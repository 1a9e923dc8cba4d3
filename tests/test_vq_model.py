"""Motion VQ-VAE: encode/decode consistency, cropping, batching, gradients, state, presets."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from mgpt.vq.config import VQConfig, as_vq_config, vq_config_from_preset
from mgpt.vq.errors import VQConfigError, VQInputError, VQStateError
from mgpt.vq.losses import VQLoss, joint_position_slice
from mgpt.vq.model import PAD_CODE, MotionVQVAE, codes_to_list, pad_codes

REPO = Path(__file__).resolve().parents[1]


def _trained_tiny(steps: int = 1, seed: int = 0, **overrides) -> MotionVQVAE:
    """A tiny model whose codebook has been seeded by `steps` training forwards."""
    torch.manual_seed(seed)
    model = MotionVQVAE(vq_config_from_preset("tiny", **overrides))
    model.train()
    for _ in range(steps):
        model(torch.randn(4, 32, model.cfg.feature_dim))
    return model.eval()


def _tiny_with_distinct_codes(**overrides) -> MotionVQVAE:
    """A tiny model whose codes are the (distinct) latents of 128 random frames' windows.

    A one-step-trained codebook holds duplicate codes (fewer latents than codes), and which
    duplicate wins a tie can change with float rounding; distinct codes make code equality a
    fair test of the encoder.
    """
    torch.manual_seed(0)
    model = MotionVQVAE(vq_config_from_preset("tiny", **overrides)).eval()
    with torch.no_grad():
        # Trained norms have non-zero shifts, which would put values into padded frames.
        for module in model.modules():
            if isinstance(module, torch.nn.LayerNorm):
                module.bias.normal_()
        latents = model.encoder(torch.randn(8, 64, 263).transpose(1, 2), torch.full((8,), 64))
        quantizer = model.quantizer
        quantizer.codebook.copy_(latents.transpose(1, 2).reshape(-1, latents.shape[1]))
        quantizer.ema_embed_sum.copy_(quantizer.codebook)
        quantizer.initialised.fill_(True)
    return model


def test_decode_of_encode_equals_decoder_of_quantised_latents():
    model = _trained_tiny()
    features = torch.randn(3, 40, 263)
    lengths = torch.tensor([40, 28, 12])
    codes, code_lengths = model.encode(features, lengths)
    decoded = model.decode(codes, code_lengths)
    # By hand: encoder -> nearest code -> codebook vectors -> decoder.
    latents = model.encoder(features.transpose(1, 2), lengths)
    nearest = model.quantizer.nearest_codes(latents.transpose(1, 2).reshape(-1, latents.shape[1]))
    quantised = model.quantizer.codebook[nearest].reshape(3, -1, latents.shape[1]).transpose(1, 2)
    expected = model.decoder(quantised, lengths // 4).transpose(1, 2)
    assert torch.equal(decoded, expected)
    # The eval forward (straight-through path) reconstructs the same features.
    mask = torch.arange(40)[None, :] < lengths[:, None]
    recon, out = model(features, mask)
    assert torch.allclose(recon, decoded, atol=1e-5)
    assert torch.equal(out["indices"], codes)


@pytest.mark.parametrize(
    ("frames", "lengths", "code_lengths"),
    [(64, [64, 40], [16, 10]), (30, [30, 17, 5], [7, 4, 1])],
)
def test_shapes_and_cropping_of_the_remainder_frames(frames, lengths, code_lengths):
    model = _trained_tiny()
    features = torch.randn(len(lengths), frames, 263)
    codes, got_lengths = model.encode(features, torch.tensor(lengths))
    assert got_lengths.tolist() == code_lengths
    assert codes.shape == (len(lengths), frames // 4)
    for row, n in zip(codes, code_lengths):
        assert bool((row[:n] >= 0).all()) and bool((row[n:] == PAD_CODE).all())
    decoded = model.decode(codes, got_lengths)
    assert decoded.shape == (len(lengths), (frames // 4) * 4, 263)
    for clip, n in zip(decoded, code_lengths):
        assert bool((clip[n * 4 :] == 0).all()) and bool((clip[: n * 4] != 0).any())
    mask = torch.arange(frames)[None, :] < torch.tensor(lengths)[:, None]
    recon, out = model(features, mask)
    assert recon.shape == decoded.shape
    assert out["mask"].sum(1).tolist() == [n * 4 for n in code_lengths]


@pytest.mark.parametrize(("activation", "norm"), [("relu", "none"), ("gelu", "layer")])
def test_codes_do_not_depend_on_batch_padding(activation, norm):
    model = _tiny_with_distinct_codes(activation=activation, norm=norm)
    features = torch.randn(3, 48, 263)
    lengths = torch.tensor([48, 20, 9])
    codes, code_lengths = model.encode(features, lengths)
    assert len(set(codes[0].tolist())) > 3  # codes that say something about the clip
    latents = model.encoder(features.transpose(1, 2), code_lengths * 4)
    decoded = model.decode(codes, code_lengths)
    for i, n in enumerate(lengths.tolist()):
        alone, _ = model.encode(features[i : i + 1, :n])
        assert torch.equal(alone[0], codes[i, : code_lengths[i]])
        n4 = (n // 4) * 4
        alone_latents = model.encoder(features[i : i + 1, :n4].transpose(1, 2), torch.tensor([n4]))
        assert torch.allclose(alone_latents[0], latents[i, :, : n4 // 4], atol=1e-5)
        alone_decoded = model.decode(alone)
        assert torch.allclose(alone_decoded[0], decoded[i, :n4], atol=1e-5)


def test_list_codes_round_trip_through_padding():
    model = _trained_tiny()
    codes, code_lengths = model.encode(torch.randn(2, 24, 263), torch.tensor([24, 8]))
    as_list = codes_to_list(codes, code_lengths)
    assert [len(c) for c in as_list] == [6, 2]
    padded, lengths = pad_codes(as_list)
    assert torch.equal(padded, codes) and torch.equal(lengths, code_lengths)
    assert torch.equal(model.decode(as_list), model.decode(codes, code_lengths))


def test_straight_through_gradient_reaches_the_encoder():
    # Without the commitment term the only path to the encoder is through the quantizer.
    torch.manual_seed(0)
    model = MotionVQVAE(vq_config_from_preset("tiny", w_commit=0.0)).train()
    _, out = model(torch.randn(2, 16, 263))
    out["loss"].backward()
    grads = [p.grad for p in model.encoder.parameters()]
    assert all(g is not None for g in grads)
    assert sum(g.abs().sum().item() for g in grads) > 0.0


def test_state_dict_round_trip_keeps_the_ema_state(tmp_path):
    model = _trained_tiny(steps=3, seed=1).train()
    path = tmp_path / "vq.pt"
    torch.save(model.state_dict(), path)
    loaded = MotionVQVAE(vq_config_from_preset("tiny"))
    loaded.load_state_dict(torch.load(path, weights_only=True))
    loaded.train()
    for name in ("codebook", "ema_cluster_size", "ema_embed_sum", "initialised"):
        assert torch.equal(getattr(loaded.quantizer, name), getattr(model.quantizer, name)), name
    assert loaded.quantizer.is_initialised
    assert loaded.codebook_metadata() == model.codebook_metadata()
    assert loaded.codebook_metadata()["frames_per_code"] == 4
    # The next training step continues the EMA on both: a re-seeded codebook would differ.
    batch = torch.randn(4, 32, 263)
    torch.manual_seed(5)
    model(batch)
    torch.manual_seed(5)
    loaded(batch)
    assert torch.equal(loaded.quantizer.codebook, model.quantizer.codebook)
    assert torch.equal(loaded.quantizer.ema_cluster_size, model.quantizer.ema_cluster_size)


def test_fresh_model_refuses_to_tokenise():
    model = MotionVQVAE(vq_config_from_preset("tiny")).eval()
    with pytest.raises(VQStateError, match="never initialised"):
        model.encode(torch.randn(1, 8, 263))


def test_bad_inputs_raise_readable_errors():
    model = _trained_tiny()
    with pytest.raises(VQInputError, match="263"):
        model.encode(torch.randn(1, 8, 251))
    with pytest.raises(VQInputError, match="fewer than 4 frames"):
        model.encode(torch.randn(2, 8, 263), torch.tensor([8, 3]))
    with pytest.raises(VQInputError, match="prefix"):
        model(torch.randn(1, 8, 263), torch.tensor([[False, True] * 4]))
    with pytest.raises(VQInputError, match=r"outside \[0, 128\)"):
        model.decode(torch.tensor([[1, 128, 3]]))
    with pytest.raises(VQInputError, match="outside"):
        model.decode(torch.tensor([[1, -1, PAD_CODE]]), torch.tensor([2]))
    # Padding past a clip's length may hold anything.
    assert model.decode(torch.tensor([[1, 2, PAD_CODE]]), torch.tensor([2])).shape == (1, 12, 263)


def test_joint_term_uses_the_position_slice_of_each_skeleton():
    assert joint_position_slice(263) == slice(4, 67)
    assert joint_position_slice(251) == slice(4, 64)
    with pytest.raises(VQConfigError, match="w_joints=0"):
        joint_position_slice(100)
    loss = VQLoss(VQConfig(feature_dim=251))
    target = torch.zeros(1, 8, 251)
    mask = torch.ones(1, 8, dtype=torch.bool)
    commit = torch.tensor(0.0)
    inside, outside = target.clone(), target.clone()
    inside[..., 10] = 1.0  # a joint-position dim
    outside[..., 100] = 1.0  # a rotation dim
    assert loss(inside, target, mask, commit)["loss_joints"] > 0
    assert loss(outside, target, mask, commit)["loss_joints"] == 0
    assert loss(outside, target, mask, commit)["loss_features"] > 0


def test_losses_ignore_padded_frames_and_follow_the_weights():
    cfg = VQConfig(feature_dim=263, w_features=1.0, w_joints=0.5, w_commit=0.02)
    loss = VQLoss(cfg)
    target = torch.zeros(2, 8, 263)
    mask = torch.arange(8)[None, :] < torch.tensor([8, 4])[:, None]
    recon = torch.full_like(target, 0.5)
    garbage = recon.clone()
    garbage[1, 4:] = 1e6
    commit = torch.tensor(2.0)
    clean, noisy = loss(recon, target, mask, commit), loss(garbage, target, mask, commit)
    assert torch.equal(clean["loss"], noisy["loss"])
    # smooth L1 of 0.5 is 0.5 * 0.5**2 = 0.125 on every valid element.
    assert clean["loss_features"].item() == pytest.approx(0.125)
    assert clean["loss"].item() == pytest.approx(0.125 + 0.5 * 0.125 + 0.02 * 2.0)
    # The heading term reads dim 0 (the root's angular velocity) only, with its own weight.
    heading = VQLoss(VQConfig(feature_dim=263, w_heading=3.0))
    turned, posed = target.clone(), target.clone()
    turned[..., 0] = 1.0
    posed[..., 1:] = 1.0
    assert heading(posed, target, mask, commit)["loss_heading"] == 0
    turned_terms = heading(turned, target, mask, commit)
    assert turned_terms["loss_heading"].item() == pytest.approx(0.5)  # smooth L1 of 1 is 0.5
    assert turned_terms["loss"].item() == pytest.approx(0.5 / 263 + 3.0 * 0.5 + 0.02 * 2.0)
    with pytest.raises(VQConfigError, match="w_heading"):
        VQLoss(as_vq_config({"feature_dim": 263, "w_heading": -1.0}))


def test_yaml_merged_into_the_structured_config_builds_the_model():
    merged = OmegaConf.merge(OmegaConf.structured(VQConfig), OmegaConf.load(REPO / "mgpt/conf/model/vq/tiny.yaml"))
    model = MotionVQVAE(merged)
    assert model.cfg == vq_config_from_preset("tiny")


def test_preset_errors_are_readable():
    with pytest.raises(VQConfigError, match="known presets"):
        vq_config_from_preset("huge")
    with pytest.raises(VQConfigError, match="unknown VQConfig fields"):
        vq_config_from_preset("tiny", widht=3)
    with pytest.raises(VQConfigError, match="activation"):
        vq_config_from_preset("tiny", activation="tanh")
    assert vq_config_from_preset("tiny", codebook_size=256).codebook_size == 256


def test_model_accepts_a_mapping_config():
    model = MotionVQVAE({"preset": "tiny", "width": 64, "feature_dim": 251})
    assert model.cfg.feature_dim == 251 and model.cfg.width == 64


def test_tiny_preset_is_small_and_base_preset_builds():
    tiny = MotionVQVAE(vq_config_from_preset("tiny"))
    assert 100_000 < tiny.num_parameters() < 1_000_000
    base = MotionVQVAE(vq_config_from_preset("base"))
    assert 10_000_000 < base.num_parameters() < 40_000_000
    assert len(base.encoder.downs) == 2
    dilations = [b.conv_dilated.dilation[0] for b in base.encoder.stacks[0].blocks]
    assert dilations == [1, 3, 9]
    assert base.quantizer.codebook.shape == (512, 512)
    recon, out = base.train()(torch.randn(1, 8, 263))
    assert recon.shape == (1, 8, 263) and out["indices"].shape == (1, 2)


def test_tiny_model_learns_to_reconstruct_a_small_batch():
    torch.manual_seed(0)
    model = MotionVQVAE(vq_config_from_preset("tiny")).train()
    # Smooth random curves, like normalised motion features.
    features = torch.randn(4, 8, 263).repeat_interleave(4, dim=1)
    features = torch.nn.functional.avg_pool1d(
        features.transpose(1, 2), 5, stride=1, padding=2, count_include_pad=False
    ).transpose(1, 2)
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(60):
        _, out = model(features)
        optimizer.zero_grad()
        out["loss"].backward()
        optimizer.step()
        losses.append(out["loss_features"].item())
    assert losses[-1] < 0.5 * losses[0]
    assert out["used_codes"].item() > 4 and out["perplexity"].item() > 4.0
