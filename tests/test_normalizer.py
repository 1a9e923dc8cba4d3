"""Feature normalisation: statistics, files, streaming fit."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mgpt.motion import MotionShapeError, MotionValueError, Normalizer
from mgpt.motion.normalizer import feature_groups

RNG = np.random.default_rng(0)


def test_normalize_denormalize_numpy_and_torch():
    norm = Normalizer(np.array([1.0, -2.0, 0.5]), np.array([2.0, 0.5, 0.0]), eps=1e-3)
    x = RNG.normal(size=(7, 3))
    z = norm.normalize(x)
    np.testing.assert_allclose(z[:, 0], (x[:, 0] - 1.0) / 2.0)
    np.testing.assert_allclose(z[:, 2], (x[:, 2] - 0.5) / 1e-3)  # zero std guarded by eps
    np.testing.assert_allclose(norm.denormalize(z), x, atol=1e-9)
    xt = torch.tensor(x, dtype=torch.float32)
    zt = norm.normalize(xt)
    assert isinstance(zt, torch.Tensor) and zt.dtype == torch.float32
    np.testing.assert_allclose(zt.numpy(), z, rtol=1e-5, atol=1e-3)
    with pytest.raises(MotionShapeError, match="3 dims"):
        norm.normalize(np.zeros((2, 4)))
    with pytest.raises(MotionShapeError):
        Normalizer(np.zeros(3), np.ones(4))
    with pytest.raises(MotionValueError):
        Normalizer(np.zeros(3), -np.ones(3))


def test_fit_streaming_matches_concatenation():
    clips = [RNG.normal(loc=1e4, scale=3.0, size=(n, 5)) for n in (3, 50, 1, 17)]
    fitted = Normalizer.fit(iter(clips))
    everything = np.concatenate(clips)
    np.testing.assert_allclose(fitted.mean, everything.mean(0), rtol=1e-12)
    np.testing.assert_allclose(fitted.std, everything.std(0), rtol=1e-9)
    with pytest.raises(MotionShapeError, match="clip 1"):
        Normalizer.fit([np.zeros((3, 5)), np.zeros((3, 4))])
    with pytest.raises(MotionValueError, match="no frames"):
        Normalizer.fit([])


def test_fit_pools_std_inside_groups():
    clips = [RNG.normal(size=(40, 263)) * np.linspace(0.1, 2.0, 263) for _ in range(3)]
    groups = feature_groups("humanml3d")
    fitted = Normalizer.fit(clips, groups=groups)
    raw = np.concatenate(clips).std(0)
    for group in groups:
        np.testing.assert_allclose(fitted.std[group], raw[group].mean())


def test_dataset_std_is_grouped_like_fit(shared_data):
    norm = Normalizer.from_folder(shared_data / "humanml3d_mini")
    assert norm.dim == 263
    for group in feature_groups("humanml3d"):
        assert np.unique(norm.std[group]).size == 1


@pytest.mark.parametrize("target", ["stats.npz", "stats.json", "folder"])
def test_save_and_load_round_trip(tmp_path, target):
    norm = Normalizer(RNG.normal(size=6).astype(np.float32), RNG.uniform(0.5, 1, size=6).astype(np.float32))
    path = norm.save(tmp_path / target)
    loaded = Normalizer.from_file(path)
    np.testing.assert_allclose(loaded.mean, norm.mean, rtol=1e-7)
    np.testing.assert_allclose(loaded.std, norm.std, rtol=1e-7)


def test_bad_files_raise(tmp_path):
    (tmp_path / "bad.json").write_text(json.dumps({"mean": [0.0]}))
    with pytest.raises(MotionValueError, match="'mean' and 'std'"):
        Normalizer.from_file(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError, match="Mean.npy"):
        Normalizer.from_folder(tmp_path)
    with pytest.raises(MotionValueError, match="unsupported"):
        Normalizer.from_file(tmp_path / "stats.txt")
    np.save(tmp_path / "Mean.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    np.save(tmp_path / "Std.npy", np.ones(1))
    with pytest.raises(ValueError):  # np.load(allow_pickle=False) refuses object arrays
        Normalizer.from_folder(tmp_path)
