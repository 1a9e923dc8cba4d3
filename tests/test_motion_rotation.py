"""Invariants of the quaternion / rotation helpers on random data, numpy and torch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mgpt.motion.quaternion import (
    cont6d_to_matrix,
    cont6d_to_quat,
    matrix_to_cont6d,
    matrix_to_quat,
    qbetween,
    qfix,
    qinv,
    qmul,
    qrot,
    quat_about_y,
    quat_from_axis_angle,
    quat_to_cont6d,
    quat_to_matrix,
)

RNG = np.random.default_rng(0)


def _random_quats(n: int) -> np.ndarray:
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _same_rotation(a: np.ndarray, b: np.ndarray, atol: float = 1e-9) -> None:
    """q and -q are the same rotation."""
    dots = np.abs((a * b).sum(-1))
    np.testing.assert_allclose(dots, 1.0, atol=atol)


def test_qrot_matches_matrix_and_preserves_norm():
    q = _random_quats(200)
    v = RNG.normal(size=(200, 3))
    rotated = qrot(q, v)
    np.testing.assert_allclose(rotated, np.einsum("nij,nj->ni", quat_to_matrix(q), v), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(rotated, axis=-1), np.linalg.norm(v, axis=-1), atol=1e-12)


def test_qmul_composes_rotations_and_inverse_undoes():
    a, b = _random_quats(100), _random_quats(100)
    v = RNG.normal(size=(100, 3))
    np.testing.assert_allclose(qrot(qmul(a, b), v), qrot(a, qrot(b, v)), atol=1e-12)
    np.testing.assert_allclose(qmul(a, qinv(a)), np.tile([1.0, 0, 0, 0], (100, 1)), atol=1e-12)


def test_matrices_are_orthonormal_and_round_trip():
    q = _random_quats(300)
    m = quat_to_matrix(q)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    back = matrix_to_quat(m)
    assert (back[:, 0] >= 0).all()
    _same_rotation(back, q)


def test_matrix_to_quat_near_half_turns():
    axes = RNG.normal(size=(50, 3))
    q = quat_from_axis_angle(axes, np.full(50, np.pi - 1e-7))
    _same_rotation(matrix_to_quat(quat_to_matrix(q)), q)


def test_cont6d_round_trips_and_orthonormalises():
    q = _random_quats(100)
    d6 = quat_to_cont6d(q)
    m = quat_to_matrix(q)
    np.testing.assert_allclose(d6[:, :3], m[:, :, 0], atol=1e-12)  # column 0 first
    np.testing.assert_allclose(d6[:, 3:], m[:, :, 1], atol=1e-12)
    np.testing.assert_allclose(cont6d_to_matrix(d6), m, atol=1e-12)
    _same_rotation(cont6d_to_quat(d6), q)
    noisy = cont6d_to_matrix(d6 * 3.0 + RNG.normal(scale=0.1, size=d6.shape))
    np.testing.assert_allclose(noisy @ np.swapaxes(noisy, -1, -2), np.broadcast_to(np.eye(3), noisy.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(noisy), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrix_to_cont6d(m), d6)


def test_qbetween_turns_u_onto_v_including_opposites():
    u = RNG.normal(size=(100, 3))
    v = RNG.normal(size=(100, 3))
    v[:5] = -u[:5] * 2.0  # opposite directions
    v[5] = u[5]  # identical
    q = qbetween(u, v)
    assert np.isfinite(q).all()
    turned = qrot(q, u / np.linalg.norm(u, axis=-1, keepdims=True))
    np.testing.assert_allclose(turned, v / np.linalg.norm(v, axis=-1, keepdims=True), atol=1e-9)
    np.testing.assert_allclose(q[5], [1.0, 0, 0, 0], atol=1e-12)


def test_quat_about_y_and_axis_angle_agree():
    angles = RNG.uniform(-3, 3, size=20)
    q = quat_about_y(angles)
    np.testing.assert_allclose(q, quat_from_axis_angle(np.tile([0.0, 2.0, 0.0], (20, 1)), angles), atol=1e-12)
    v = np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(qrot(q, v), np.stack([np.cos(angles), 0 * angles, -np.sin(angles)], -1), atol=1e-12)


def test_qfix_makes_sequence_continuous_without_changing_rotations():
    q = _random_quats(1)[0] + np.cumsum(RNG.normal(scale=0.05, size=(50, 4)), 0)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    signs = RNG.choice([-1.0, 1.0], size=(50, 1))
    flipped = q * signs
    fixed = qfix(flipped[:, None])[:, 0]
    assert ((fixed[1:] * fixed[:-1]).sum(-1) >= 0).all()
    _same_rotation(fixed, q)
    fixed_t = qfix(torch.tensor(flipped[:, None]))[:, 0].numpy()
    np.testing.assert_allclose(fixed_t, fixed)


@pytest.mark.parametrize("fn", [quat_to_matrix, quat_to_cont6d, lambda q: matrix_to_quat(quat_to_matrix(q))])
def test_torch_agrees_with_numpy(fn):
    q = _random_quats(64)
    out_np = fn(q)
    out_t = fn(torch.tensor(q))
    assert isinstance(out_t, torch.Tensor)
    np.testing.assert_allclose(out_t.numpy(), out_np, atol=1e-12)


def test_torch_helpers_are_differentiable():
    q = torch.tensor(_random_quats(8), requires_grad=True)
    v = torch.tensor(RNG.normal(size=(8, 3)))
    d6 = torch.tensor(RNG.normal(size=(8, 6)), requires_grad=True)
    loss = qrot(qmul(q, qinv(q.detach())), v).sum() + cont6d_to_matrix(d6).sum()
    loss.backward()
    assert torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0
    assert torch.isfinite(d6.grad).all() and d6.grad.abs().sum() > 0
    np.testing.assert_allclose(
        qbetween(q.detach()[:, 1:], v).numpy(), qbetween(q.detach()[:, 1:].numpy(), v.numpy()), atol=1e-12
    )
