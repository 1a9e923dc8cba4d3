"""The inference bundle: save_pretrained -> from_pretrained round trip, integrity checks, the
semantics of every task method and request validation. That loading imports no training stack
(Lightning, Hydra) is checked in a subprocess by tests/test_cli.py, together with the CLI's
no-traceback guarantee, so that one fresh interpreter serves both."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from bundle_testing import random_features, tiny_motiongpt

from mgpt.bundle import BundleError, MotionGPT, MotionInputError, RequestError
from mgpt.bundle.spec import MANIFEST_FILE, BundleSpec
from mgpt.lm.vocab import MASKED_CODE
from mgpt.motion import features_to_joints


@pytest.fixture(scope="module")
def model():
    return tiny_motiongpt()


@pytest.fixture(scope="module")
def bundle(model, tmp_path_factory):
    return model.save_pretrained(tmp_path_factory.mktemp("bundle") / "tiny")


@pytest.fixture(scope="module")
def loaded(bundle):
    return MotionGPT.from_pretrained(bundle, device="cpu")


def _same_state(a: torch.nn.Module, b: torch.nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        assert torch.equal(sa[key], sb[key]), key


def test_round_trip_gives_identical_models_and_outputs(model, loaded):
    _same_state(model.vq, loaded.vq)
    _same_state(model.lm, loaded.lm)
    np.testing.assert_array_equal(model.normalizer.mean, loaded.normalizer.mean)
    np.testing.assert_array_equal(model.normalizer.std, loaded.normalizer.std)
    assert loaded.spec == model.spec and len(loaded.vocab) == len(model.vocab)
    for seconds in (None, 2.0):
        a, b = (m.generate("a man walks", seconds=seconds, mode="greedy")[0] for m in (model, loaded))
        assert a.token_ids == b.token_ids
        np.testing.assert_array_equal(a.features, b.features)
        np.testing.assert_array_equal(a.joints, b.joints)
    sampled = [m.generate("someone jumps", n=3, seed=5) for m in (model, loaded)]
    assert [r.token_ids for r in sampled[0]] == [r.token_ids for r in sampled[1]]
    assert len({c for r in sampled[0] for c in r.codes.tolist()}) > 3  # varied enough to tell models apart
    motion = random_features(40)
    assert model.caption(motion).token_ids == loaded.caption(motion).token_ids


def test_compile_decoder_reaches_the_generator(bundle, loaded):
    """from_pretrained(compile_decoder=True) (mgpt-eval --compile-decoder) serves answers through
    the compiled lean step; the compiled path itself is tested in test_lean_decode.py."""
    compiled = MotionGPT.from_pretrained(bundle, device="cpu", compile_decoder=True)
    assert compiled.generator.compile_decoder and not loaded.generator.compile_decoder


def test_bundle_files_and_manifest(bundle, model):
    names = {p.relative_to(bundle).as_posix() for p in bundle.rglob("*") if p.is_file()}
    assert {
        "bundle.json",
        "vq.safetensors",
        "stats.npz",
        "manifest.json",
        "lm/config.json",
        "lm/motion_vocab.json",
    } <= names
    manifest = json.loads((bundle / MANIFEST_FILE).read_text())
    # Every file is hashed but the model card (documentation that mgpt-eval may rewrite).
    assert set(manifest["files"]) == names - {MANIFEST_FILE, "README.md"} and "README.md" in names
    spec = json.loads((bundle / "bundle.json").read_text())
    assert spec["format_version"] == 2 and spec["codebook_size"] == model.spec.codebook_size
    assert spec["skeleton"] == "humanml3d" and spec["fps"] == 20.0 and "t2m" in spec["tasks"]


def test_corrupted_or_foreign_bundles_are_refused(bundle, tmp_path):
    broken = Path(shutil.copytree(bundle, tmp_path / "broken"))
    data = bytearray((broken / "stats.npz").read_bytes())
    data[-40] ^= 0xFF
    (broken / "stats.npz").write_bytes(data)
    with pytest.raises(BundleError, match="stats.npz does not match"):
        MotionGPT.from_pretrained(broken, device="cpu")
    future = Path(shutil.copytree(bundle, tmp_path / "future"))
    spec = json.loads((future / "bundle.json").read_text())
    (future / "bundle.json").write_text(json.dumps({**spec, "format_version": 99}))
    with pytest.raises(BundleError, match="format_version 99"):
        MotionGPT.from_pretrained(future, device="cpu")
    with pytest.raises(BundleError, match="no model bundle"):
        MotionGPT.from_pretrained(tmp_path / "absent")


def test_save_refuses_to_overwrite_unless_asked(model, bundle, tmp_path):
    target = tmp_path / "b"
    target.mkdir()
    (target / "keep.txt").write_text("x")
    with pytest.raises(BundleError, match="not empty"):
        model.save_pretrained(target)
    model.save_pretrained(target, overwrite=True)
    assert not (target / "keep.txt").exists() and BundleSpec.load(target) == model.spec


def test_generate_honours_duration_and_count(model):
    results = model.generate("a person waves the right hand", seconds=3, n=2, seed=0)
    assert len(results) == 2
    for r in results:
        assert r.num_frames == 60 and r.joints.shape == (60, 22, 3) and len(r.codes) == 15
        assert r.label == "a person waves the right hand" and "3 seconds" in r.prompt
    free = model.generate("a person waves", n=1)[0]
    assert 1 <= len(free.codes) <= model.spec.lm.decoding.max_motion_codes


def test_verbs_decode_with_the_bundles_per_task_settings(model):
    assert model.task_decoding("t2m").mode == "sample" and model.task_decoding("t2m").top_k == 50
    assert model.task_decoding("m2t").mode == "greedy"
    draws = {tuple(model.generate("a man walks", seed=seed)[0].codes.tolist()) for seed in range(4)}
    assert len(draws) > 1  # text-to-motion samples by default
    greedy = {tuple(model.generate("a man walks", seed=seed, mode="greedy")[0].codes.tolist()) for seed in range(3)}
    assert len(greedy) == 1  # ... unless the call says otherwise
    motion = random_features(40)
    assert len({model.caption(motion, seed=seed).text for seed in range(3)}) == 1  # captions are greedy
    assert len({tuple(model.caption(motion, seed=seed, mode="sample").token_ids) for seed in range(6)}) > 1


def test_generate_honours_a_range_of_seconds(model):
    for bounds, low, high in (
        ({"max_seconds": 1.1}, 4, 22),
        ({"min_seconds": 1.0}, 20, 48),
        ({"min_seconds": 0.6, "max_seconds": 0.9}, 12, 18),
    ):
        for result in model.generate("a man walks", n=3, seed=1, **bounds):
            assert low <= result.num_frames <= high, (bounds, result.num_frames)
    prompt = model.generate("a man walks", max_seconds=2.5, template_id=1)[0].prompt
    assert "2.5 seconds" in prompt
    with pytest.raises(RequestError, match="not both"):
        model.generate("walk", seconds=2, max_seconds=3)
    with pytest.raises(RequestError, match="above max_seconds"):
        model.generate("walk", min_seconds=3, max_seconds=2)
    with pytest.raises(RequestError, match="template_id"):
        model.generate("walk", max_seconds=2, template_id=999)


def test_predict_shows_the_whole_motion_and_appends(model):
    motion = random_features(41)  # 10 codes; the extra frame is cropped
    given = model.encode_motion(motion)
    out = model.predict(motion, seconds=1.0)
    assert len(given) == 10 and len(out.codes) == 5
    assert model.vocab.motion_to_string(given) in out.prompt  # all of it, not the protocol's 20%
    assert out.num_frames == 60 and out.given.sum() == 40 and out.given[:40].all()
    np.testing.assert_allclose(out.features, model.decode_codes([torch.tensor(given + out.codes.tolist())])[0])


def test_inbetween_keeps_both_ends(model):
    motion = random_features(48)  # 12 codes
    codes = model.encode_motion(motion)
    out = model.inbetween(motion, keep=0.25)
    assert len(out.codes) == 6 and out.num_frames == 48
    shown = codes[:3] + [MASKED_CODE] * 6 + codes[9:]
    assert model.vocab.motion_to_string(shown) in out.prompt
    assert out.given.sum() == 24 and out.given[:12].all() and out.given[-12:].all() and not out.given[12:36].any()


def test_caption_reads_features_and_joints(model):
    features = random_features(40)
    joints = features_to_joints(features, skeleton="humanml3d")
    by_features, by_joints = model.caption(features), model.caption(joints)
    assert by_features.features is None and by_features.text
    assert len(model.encode_motion(joints)) == 9  # joints give one feature frame fewer
    assert by_joints.codes.numel() == 0


def _bias_first_token(model, token_id):
    """A hook that makes `token_id` the model's clear favourite at every step."""

    def hook(module, inputs, output):
        output = output.clone()
        output[..., token_id] += 1e4
        return output

    return model.lm.lm_head.register_forward_hook(hook)


def test_ask_answers_motion_or_text_as_the_model_prefers(model):
    motion = random_features(40)
    text_out = model.ask("What happens in <motion> ?", motion=motion, answer="text")
    assert text_out.task == "ask" and text_out.features is None and text_out.text
    assert model.vocab.motion_to_string(model.encode_motion(motion)) in text_out.prompt
    assert model.ask("Describe this", motion=motion, answer="text").prompt.endswith("<motion_end>")
    handle = _bias_first_token(model, model.vocab.motion_start_id)
    try:
        assert model.ask("show a jump").has_motion
    finally:
        handle.remove()
    word = model.vocab.encode("walk", add_eos=False)[0]
    handle = _bias_first_token(model, word)
    try:
        assert not model.ask("show a jump").has_motion
    finally:
        handle.remove()


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda m: m.generate("   "), RequestError, "empty"),
        (lambda m: m.generate("walk", seconds=0), RequestError, "positive"),
        (lambda m: m.generate("walk", seconds=-2), RequestError, "positive"),
        (lambda m: m.generate("walk", seconds=float("nan")), RequestError, "positive"),
        (lambda m: m.generate("walk", seconds=9.9), RequestError, "9.8 s"),
        (lambda m: m.generate("walk", seconds=0.1), RequestError, "one motion code"),
        (lambda m: m.generate("walk", n=0), RequestError, "n must be"),
        (lambda m: m.generate("walk", colour="red"), RequestError, "unknown decoding"),
        (lambda m: m.caption(np.zeros((40, 10))), MotionInputError, "not a motion"),
        (lambda m: m.caption(np.full((40, 263), np.nan)), MotionInputError, "NaN"),
        (lambda m: m.caption(np.zeros((40, 251))), MotionInputError, "kit motion"),
        (lambda m: m.caption(np.zeros((2, 263))), MotionInputError, "at least 4"),
        (lambda m: m.caption(np.zeros((300, 263))), MotionInputError, "at most 196"),
        (lambda m: m.inbetween(random_features(40), keep=0.5), RequestError, "keep"),
        (lambda m: m.inbetween(random_features(8), keep=0.25), MotionInputError, "too short"),
        (lambda m: m.ask("describe <motion>"), RequestError, "no motion"),
        (lambda m: m.ask("a <motion> and <motion>", motion=random_features(8)), RequestError, "placeholders"),
        (lambda m: m.ask("hi", answer="both"), RequestError, "answer"),
    ],
)
def test_bad_requests_raise_clear_errors(model, call, error, message):
    with pytest.raises(error, match=message):
        call(model)
