"""Inverse/forward kinematics on a `Skeleton`, retargeting and the canonical placement of a clip.

All functions are numpy, float64 inside, over (T, J, 3) joint arrays with Y up.
"""

from __future__ import annotations

import numpy as np

from mgpt.motion.errors import MotionShapeError, MotionValueError
from mgpt.motion.quaternion import normalize, qbetween, qinv, qmul, qrot
from mgpt.motion.skeleton import Skeleton

_UP = np.array([0.0, 1.0, 0.0])
_FORWARD = np.array([0.0, 0.0, 1.0])
# Sigma (frames) of the Gaussian that smooths the per-frame forward direction of the root.
FORWARD_SMOOTHING_SIGMA = 20.0


def check_joints(joints: np.ndarray, skel: Skeleton, min_frames: int = 1) -> np.ndarray:
    """Validate a (T, J, 3) clip for `skel` and return it as float64; clear errors otherwise."""
    arr = np.asarray(joints)
    if arr.ndim != 3 or arr.shape[1:] != (skel.num_joints, 3):
        raise MotionShapeError(
            f"expected joints of shape (T, {skel.num_joints}, 3) for skeleton {skel.name!r}, got {arr.shape}"
        )
    if arr.shape[0] < min_frames:
        raise MotionShapeError(f"need at least {min_frames} frames, got {arr.shape[0]}")
    if not np.issubdtype(arr.dtype, np.number):
        raise MotionValueError(f"joints must be numeric, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        raise MotionValueError("joints contain NaN or Inf")
    return arr


def _bone_directions(joints: np.ndarray, skel: Skeleton) -> np.ndarray:
    """(T, J, 3) unit direction of each bone (row 0, the root, is zero)."""
    parents = np.array(skel.parents)
    parents[0] = 0
    bones = joints - joints[:, parents]
    lengths = np.linalg.norm(bones[:, 1:], axis=-1)
    if (lengths <= 1e-12).any():
        frame, joint = np.argwhere(lengths <= 1e-12)[0]
        raise MotionValueError(
            f"zero-length bone ending at joint {joint + 1} ({skel.joint_names[joint + 1]}) "
            f"in frame {frame}: bone directions are undefined"
        )
    bones[:, 1:] /= lengths[..., None]
    return bones


def facing_forward(joints: np.ndarray, skel: Skeleton, ik_convention: bool) -> np.ndarray:
    """(T, 3) horizontal unit forward direction = up x across, per frame.

    `face_joints` = (a, b, c, d). The consistent across vector is (j[a] - j[b]) + (j[c] - j[d])
    (for HumanML3D: right minus left hip, plus right minus left shoulder). The dataset's inverse
    kinematics pass used the hip difference with the opposite sign, (j[b] - j[a]) + (j[c] - j[d]);
    `ik_convention=True` reproduces that, which is needed to match the released features.
    """
    a, b, c, d = skel.face_joints
    hips = joints[:, b] - joints[:, a] if ik_convention else joints[:, a] - joints[:, b]
    across = normalize(hips + joints[:, c] - joints[:, d])
    return np.cross(_UP, across)


def _check_facing(forward: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Refuse frames whose hip and shoulder across vectors cancel (no facing direction)."""
    bad = np.linalg.norm(forward, axis=-1) < 1e-8
    if bad.any():
        raise MotionValueError(
            f"facing direction undefined in frame {int(np.argmax(bad))}: the across vectors of the "
            f"facing joints {skel.face_joints} cancel or are vertical"
        )
    return forward


def root_rotations(joints: np.ndarray, skel: Skeleton, smooth: bool = True) -> np.ndarray:
    """(T, 4) per-frame root rotation turning the (smoothed) forward onto +Z; identity at frame 0."""
    forward = facing_forward(joints, skel, ik_convention=True)
    if smooth:
        from scipy.ndimage import gaussian_filter1d  # lazy: scipy.ndimage costs ~0.4 s to import

        forward = gaussian_filter1d(forward, FORWARD_SMOOTHING_SIGMA, axis=0, mode="nearest")
    forward = normalize(_check_facing(forward, skel))
    root = qbetween(forward, np.broadcast_to(_FORWARD, forward.shape))
    root[0] = (1.0, 0.0, 0.0, 0.0)
    return root


def _chain_predecessors(skel: Skeleton) -> np.ndarray:
    """pred[c] = the joint whose accumulated rotation the bone ending at c is expressed in.

    Every chain starts again from the root rotation (also the arm chains that branch off the
    spine), so the first bone of a chain is relative to the root, the others to their parent.
    """
    pred = np.zeros(skel.num_joints, dtype=np.int64)
    for chain in skel.kinematic_chains:
        for parent, child in zip(chain[1:-1], chain[2:]):
            pred[child] = parent
    return pred


def inverse_kinematics(joints: np.ndarray, skel: Skeleton, smooth_forward: bool = True) -> np.ndarray:
    """(T, J, 3) positions -> (T, J, 4) local joint rotations.

    Row 0 is the root rotation (`root_rotations`). For each bone parent -> child, the rotation
    turning the child's raw offset onto the actual bone direction, expressed relative to the
    rotation accumulated along the chain so far (starting from the root rotation), is stored at
    the child's index. The accumulated rotation after a bone is that bone's world rotation, so all
    bones are solved at once.
    """
    joints = check_joints(joints, skel)
    dirs = _bone_directions(joints, skel)
    world = np.empty(joints.shape[:2] + (4,))
    world[:, 0] = root_rotations(joints, skel, smooth=smooth_forward)
    world[:, 1:] = qbetween(np.broadcast_to(skel.raw_offsets[1:], dirs[:, 1:].shape), dirs[:, 1:])
    local = qmul(qinv(world[:, _chain_predecessors(skel)]), world)
    local[:, 0] = world[:, 0]
    return local


def forward_kinematics(
    quats: np.ndarray, root_positions: np.ndarray, offsets: np.ndarray, skel: Skeleton
) -> np.ndarray:
    """(T, J, 4) local rotations + (T, 3) root path + (J, 3) offsets -> (T, J, 3) positions."""
    quats = np.asarray(quats, dtype=np.float64)
    if quats.ndim != 3 or quats.shape[1:] != (skel.num_joints, 4):
        raise MotionShapeError(f"expected (T, {skel.num_joints}, 4) rotations, got {quats.shape}")
    root_positions = np.asarray(root_positions, dtype=np.float64)
    if root_positions.shape != (quats.shape[0], 3):
        raise MotionShapeError(f"expected ({quats.shape[0]}, 3) root positions, got {root_positions.shape}")
    offsets = np.asarray(offsets, dtype=np.float64)
    joints = np.zeros(quats.shape[:2] + (3,))
    joints[:, 0] = root_positions
    for chain in skel.kinematic_chains:
        accumulated = quats[:, 0]
        for parent, child in zip(chain[:-1], chain[1:]):
            accumulated = qmul(accumulated, quats[:, child])
            joints[:, child] = qrot(accumulated, np.broadcast_to(offsets[child], (len(quats), 3))) + joints[:, parent]
    return joints


def leg_length(offsets: np.ndarray, skel: Skeleton) -> float:
    """Sum over the two leg bones of the largest absolute offset component (dataset definition)."""
    return float(sum(np.abs(offsets[j]).max() for j in skel.leg_joints))


def retarget(joints: np.ndarray, skel: Skeleton) -> np.ndarray:
    """Give the clip the skeleton's target bone lengths, keeping every bone's direction.

    Equivalent to inverse kinematics on the source followed by forward kinematics with the target
    offsets (the IK rotation maps each raw offset exactly onto the bone direction), but computed
    directly so anti-parallel bones cannot produce NaN. The root path is scaled by target / source
    leg length, the source offsets being measured on frame 0.
    """
    joints = check_joints(joints, skel)
    dirs = _bone_directions(joints, skel)
    source_offsets = skel.raw_offsets * skel.bone_lengths_of(joints[0])[:, None]
    scale = leg_length(skel.target_offsets, skel) / leg_length(source_offsets, skel)
    out = np.empty_like(joints)
    out[:, 0] = joints[:, 0] * scale
    for chain in skel.kinematic_chains:
        for parent, child in zip(chain[:-1], chain[1:]):
            out[:, child] = out[:, parent] + skel.bone_lengths[child] * dirs[:, child]
    return out


def canonicalize_joints(joints: np.ndarray, skel: Skeleton) -> np.ndarray:
    """The clip as the feature extraction sees it: retargeted, lowest point on y = 0, root at the
    XZ origin at frame 0 and facing +Z at frame 0 (consistent across vector)."""
    pos = retarget(joints, skel)
    pos[..., 1] -= pos[..., 1].min()
    pos -= pos[0, 0] * np.array([1.0, 0.0, 1.0])
    forward0 = normalize(_check_facing(facing_forward(pos[:1], skel, ik_convention=False), skel))
    turn = qbetween(forward0, _FORWARD[None])
    return qrot(turn[:, None, :], pos)
