"""Quaternion and rotation helpers, vectorised over leading dims, for numpy arrays and torch tensors.

Conventions: quaternions are (w, x, y, z) and rotate column vectors (v' = q v q*); rotation
matrices act on column vectors; the continuous 6-D rotation is the first two matrix columns,
column 0 then column 1 (Zhou et al. 2019). Every function takes numpy or torch and returns the
same kind; torch paths are differentiable.
"""

from __future__ import annotations

from typing import Any

import numpy as np

Array = Any  # np.ndarray or torch.Tensor


def _is_torch(x: Array) -> bool:
    return type(x).__module__.startswith("torch")


def _stack(parts: list[Array], like: Array) -> Array:
    if _is_torch(like):
        import torch  # only for tensor input: mgpt.motion imports without torch

        return torch.stack(parts, dim=-1)
    return np.stack(parts, axis=-1)


def _cat(parts: list[Array], like: Array) -> Array:
    if _is_torch(like):
        import torch  # only for tensor input: mgpt.motion imports without torch

        return torch.cat(parts, dim=-1)
    return np.concatenate(parts, axis=-1)


def _where(cond: Array, a: Array, b: Array) -> Array:
    if _is_torch(cond):
        import torch  # only for tensor input: mgpt.motion imports without torch

        return torch.where(cond, a, b)
    return np.where(cond, a, b)


def _sqrt(x: Array) -> Array:
    return x.sqrt() if _is_torch(x) else np.sqrt(x)


def _norm(x: Array) -> Array:
    """Euclidean norm over the last axis, keeping it."""
    return _sqrt(_dot(x, x))


def _dot(a: Array, b: Array) -> Array:
    return (a * b).sum(-1, keepdim=True) if _is_torch(a) else (a * b).sum(-1, keepdims=True)


def cross(a: Array, b: Array) -> Array:
    """Cross product over the last axis (broadcasting)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return _stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], a)


def normalize(x: Array, eps: float = 1e-12) -> Array:
    n = _norm(x)
    return x / (n.clamp_min(eps) if _is_torch(n) else np.maximum(n, eps))


def qmul(a: Array, b: Array) -> Array:
    """Hamilton product a * b (apply b first, then a)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return _stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        a,
    )


def qinv(q: Array) -> Array:
    """Inverse of a unit quaternion (its conjugate)."""
    return _cat([q[..., :1], -q[..., 1:]], q)


def qrot(q: Array, v: Array) -> Array:
    """Rotate 3-vectors v by unit quaternions q (broadcasting over leading dims)."""
    qv = q[..., 1:]
    t = 2.0 * cross(qv, v)
    return v + q[..., :1] * t + cross(qv, t)


def qbetween(u: Array, v: Array) -> Array:
    """The shortest-arc unit quaternion turning direction u onto direction v.

    For opposite directions (no unique shortest arc) it turns by 180 degrees about an axis
    orthogonal to u, instead of returning NaN.
    """
    axis = cross(u, v)
    w = _sqrt(_dot(u, u) * _dot(v, v)) + _dot(u, v)
    q = _cat([w, axis], u)
    n = _norm(q)
    scale = _sqrt(_dot(u, u) * _dot(v, v))
    degenerate = n <= 1e-9 * (scale + 1e-30)
    # Fallback axis: u x e_x, or u x e_y when u is (anti)parallel to e_x.
    e_x = u * 0.0
    e_x[..., 0] = 1.0
    e_y = u * 0.0
    e_y[..., 1] = 1.0
    ortho = cross(u, e_x)
    ortho = _where(_norm(ortho) > 1e-6 * _norm(u), ortho, cross(u, e_y))
    flip = _cat([u[..., :1] * 0.0, normalize(ortho)], u)
    return _where(degenerate, flip, q / _where(degenerate, n * 0.0 + 1.0, n))


def qfix(q: Array) -> Array:
    """Flip signs along axis 0 (time) so consecutive quaternions have a non-negative dot product.

    q is (T, ..., 4). Rotations are unchanged; differences q[t+1] * q[t]^-1 become short arcs.
    """
    if _is_torch(q):
        import torch  # only for tensor input: mgpt.motion imports without torch

        dots = (q[1:] * q[:-1]).sum(-1)
        flips = torch.cumsum((dots < 0).to(torch.int64), dim=0) % 2
        sign = torch.cat([torch.ones_like(dots[:1]), 1.0 - 2.0 * flips.to(q.dtype)], dim=0)
        return q * sign[..., None]
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumsum(dots < 0, axis=0) % 2
    sign = np.concatenate([np.ones_like(dots[:1]), 1.0 - 2.0 * flips], axis=0)
    return q * sign[..., None]


def quat_from_axis_angle(axis: Array, angle: Array) -> Array:
    """Unit quaternion for a rotation of `angle` radians (shape axis.shape[:-1]) about `axis`."""
    axis = normalize(axis)
    if _is_torch(axis):
        import torch  # only for tensor input: mgpt.motion imports without torch

        half = torch.as_tensor(angle, dtype=axis.dtype, device=axis.device)[..., None] / 2
        return torch.cat([torch.cos(half) + 0 * axis[..., :1], torch.sin(half) * axis], -1)
    half = np.asarray(angle, dtype=np.float64)[..., None] / 2
    return np.concatenate([np.cos(half) + 0 * axis[..., :1], np.sin(half) * axis], -1)


def quat_about_y(angle: Array) -> Array:
    """Rotation about +Y by `angle` radians, as (cos a/2, 0, sin a/2, 0)."""
    if _is_torch(angle):
        import torch  # only for tensor input: mgpt.motion imports without torch

        z = torch.zeros_like(angle)
        return torch.stack([torch.cos(angle / 2), z, torch.sin(angle / 2), z], -1)
    angle = np.asarray(angle, dtype=np.float64)
    z = np.zeros_like(angle)
    return np.stack([np.cos(angle / 2), z, np.sin(angle / 2), z], -1)


def quat_to_matrix(q: Array) -> Array:
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        _stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], q),
        _stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], q),
        _stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], q),
    ]
    if _is_torch(q):
        import torch  # only for tensor input: mgpt.motion imports without torch

        return torch.stack(rows, dim=-2)
    return np.stack(rows, axis=-2)


def matrix_to_quat(m: Array) -> Array:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with w >= 0.

    Uses the largest of the four candidate denominators per element, so it is stable everywhere.
    """
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    t_w = 1 + m00 + m11 + m22
    t_x = 1 + m00 - m11 - m22
    t_y = 1 - m00 + m11 - m22
    t_z = 1 - m00 - m11 + m22
    c_w = _stack([t_w, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], m)
    c_x = _stack([m[..., 2, 1] - m[..., 1, 2], t_x, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], m)
    c_y = _stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], t_y, m[..., 1, 2] + m[..., 2, 1]], m)
    c_z = _stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], t_z], m)
    traces = _stack([t_w, t_x, t_y, t_z], m)
    best = traces.argmax(-1)[..., None, None]
    cands = _stack([c_w, c_x, c_y, c_z], m)  # (..., 4 components, 4 candidates)
    if _is_torch(m):
        import torch  # only for tensor input: mgpt.motion imports without torch

        chosen = torch.take_along_dim(cands, best.expand(*best.shape[:-2], 4, 1), dim=-1)[..., 0]
    else:
        chosen = np.take_along_axis(cands, np.broadcast_to(best, best.shape[:-2] + (4, 1)), axis=-1)[..., 0]
    q = normalize(chosen)
    return _where(q[..., :1] < 0, -q, q)


def matrix_to_cont6d(m: Array) -> Array:
    """(..., 3, 3) -> (..., 6): column 0 then column 1."""
    return _cat([m[..., :, 0], m[..., :, 1]], m)


def cont6d_to_matrix(d6: Array) -> Array:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns; the third is their cross."""
    a1, a2 = d6[..., 0:3], d6[..., 3:6]
    b1 = normalize(a1)
    b2 = normalize(a2 - _dot(b1, a2) * b1)
    b3 = cross(b1, b2)
    if _is_torch(d6):
        import torch  # only for tensor input: mgpt.motion imports without torch

        return torch.stack([b1, b2, b3], dim=-1)
    return np.stack([b1, b2, b3], axis=-1)


def quat_to_cont6d(q: Array) -> Array:
    return matrix_to_cont6d(quat_to_matrix(q))


def cont6d_to_quat(d6: Array) -> Array:
    return matrix_to_quat(cont6d_to_matrix(d6))
