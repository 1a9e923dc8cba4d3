"""Joint positions -> a BVH file with a rigid skeleton and per-joint rotations.

The hierarchy is the dataset skeleton's tree (SMPL-22 for HumanML3D, MMM-21 for KIT) with one
BVH joint per skeleton joint, named after it, and an End Site on every leaf.

Rest pose and offsets. Rest directions come from the skeleton's `target_offsets` (the dataset's
canonical pose: legs and arms down, spine up, collars sideways, feet and head forward). A joint
with several children (the pelvis; spine3 for SMPL, the neck base for KIT) has to move all its
child bones with one rotation, so their rest offsets must have the clip's true relative geometry:
the axis-aligned template would misplace the hips by centimetres. Those offsets are therefore the
clip's child bone vectors averaged in the branch joint's frame (a generalised Procrustes fit,
started from the template so the rest pose keeps the template's orientation). Bone lengths are
the clip's (median over frames, `bone_lengths="clip"`) or the skeleton's target lengths.

Rotations (inverse kinematics, joints in tree order):
- a branch joint: the best-fit rotation (Kabsch) of its children's rest offsets onto the actual
  bone vectors;
- a joint with one child: its parent's world rotation followed by the shortest-arc turn of the
  rest offset onto the actual bone, seen from the parent's frame (no twist relative to the
  parent; positions cannot tell twist about a bone, so this is one valid choice of many);
- a leaf (head, wrists, toes): no rotation of its own (it follows its parent).
For a rigid clip (every HumanML3D `new_joints` file) FK of the file reproduces the joints to the
file's printed precision (about 2e-6 m on clip 000000); a non-rigid clip (e.g. a generated one) is reproduced as closely as a rigid
skeleton allows, and `BvhExport.max_error_m` says how closely.

Units and axes: the file is Y up, the body faces +Z at rest, positions in metres by default
(Blender's BVH importer reads metres at its default scale 1.0 and converts Y-up itself); choose
"cm" for tools that expect centimetres (MotionBuilder, the CMU files). Rotation channels are
"Zrotation Yrotation Xrotation" (R = Rz @ Ry @ Rx) on every joint but the root, whose yaw can
reach any angle and so gets "Yrotation Xrotation Zrotation" (gimbal lock only when lying flat).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mgpt.export.errors import ExportError
from mgpt.motion.bvh import BvhSkeleton, forward_kinematics, read_bvh, skeleton_from_offsets, write_bvh
from mgpt.motion.quaternion import qbetween, quat_to_matrix
from mgpt.motion.retarget import check_joints
from mgpt.motion.skeleton import METRES_PER_UNIT, Skeleton, get_skeleton

_PROCRUSTES_ITERATIONS = 4


@dataclass
class BvhExportConfig:
    """How `export_bvh` writes a file. Defaults suit Blender's importer."""

    units: str = "m"  # unit of the file's offsets and root positions: "m" or "cm"
    bone_lengths: str = "clip"  # "clip": median over the clip's frames; "target": the skeleton's
    rotation_order: str = "ZYX"  # channel order of every joint but the root
    root_rotation_order: str = "YXZ"  # yaw first: the root turns freely about the vertical
    end_site_fraction: float = 0.5  # End Site length as a fraction of the leaf's own bone
    fps: float | None = None  # None: the skeleton's frame rate (20 for HumanML3D)
    precision: int = 6  # decimals of the motion values (1e-6 m / 1e-6 degree)

    def __post_init__(self) -> None:
        if self.units not in ("m", "cm"):
            raise ExportError(f"BVH units must be 'm' or 'cm', got {self.units!r}")
        if self.bone_lengths not in ("clip", "target"):
            raise ExportError(f"bone_lengths must be 'clip' or 'target', got {self.bone_lengths!r}")
        for order in (self.rotation_order, self.root_rotation_order):
            if sorted(order.upper()) != ["X", "Y", "Z"]:
                raise ExportError(f"a rotation order names X, Y and Z once each, got {order!r}")
        if self.fps is not None and not self.fps > 0:
            raise ExportError(f"fps must be positive, got {self.fps}")
        if not self.end_site_fraction > 0:
            raise ExportError(f"end_site_fraction must be positive, got {self.end_site_fraction}")


@dataclass
class BvhExport:
    """What `export_bvh` wrote, and how faithfully the file reproduces the input joints."""

    path: Path
    skeleton: BvhSkeleton  # joints in skeleton order, then the end sites
    num_frames: int
    frame_time: float
    units: str
    max_error_m: float  # largest distance between FK of the file's skeleton and the input joints
    local_rotations: np.ndarray = field(repr=False)  # (T, J, 3, 3), skeleton joint order


def _children(parents: list[int]) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _kabsch(rest: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations R minimising sum_c |R @ rest[c] - actual[t, c]|^2 (proper, det +1)."""
    cov = np.einsum("ci,tcj->tij", rest, actual)
    u, _, vt = np.linalg.svd(cov)
    v = np.swapaxes(vt, -1, -2)
    ut = np.swapaxes(u, -1, -2)
    sign = np.sign(np.linalg.det(v @ ut))
    sign[sign == 0] = 1.0
    fix = np.broadcast_to(np.eye(3), cov.shape).copy()
    fix[:, 2, 2] = sign
    return v @ fix @ ut


def _branch_rest_offsets(template: np.ndarray, vectors: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Rest offsets (C, 3) of a branch joint's children: the clip's bone vectors (T, C, 3)
    averaged in the joint's frame, oriented like the template, rescaled to `lengths`."""
    shape = template
    for _ in range(_PROCRUSTES_ITERATIONS):
        rot = _kabsch(shape, vectors)
        shape = np.einsum("tji,tcj->tci", rot, vectors).mean(axis=0)
        shape = shape / np.linalg.norm(shape, axis=-1, keepdims=True) * lengths[:, None]
    return shape


def _prepare(joints: np.ndarray, skeleton: str | Skeleton) -> tuple[Skeleton, np.ndarray]:
    """Validated joints in metres (T, J, 3), float64."""
    skel = get_skeleton(skeleton)
    arr = check_joints(joints, skel)
    return skel, arr * METRES_PER_UNIT[skel.units]


def fit_bvh_skeleton(
    joints: np.ndarray, skeleton: str | Skeleton = "humanml3d", config: BvhExportConfig | None = None
) -> BvhSkeleton:
    """The rigid hierarchy (offsets in metres) a BVH of this clip uses; see the module docstring."""
    config = config or BvhExportConfig()
    skel, pos = _prepare(joints, skeleton)
    return _fit_skeleton(pos, skel, config)


def _fit_skeleton(pos: np.ndarray, skel: Skeleton, config: BvhExportConfig) -> BvhSkeleton:
    parents = list(skel.parents)
    if config.bone_lengths == "clip":
        lengths = np.median(skel.bone_lengths_of(pos), axis=0)
    else:
        lengths = skel.bone_lengths * METRES_PER_UNIT[skel.units]
    if (lengths[1:] <= 1e-9).any():
        bad = int(np.argmax(lengths[1:] <= 1e-9)) + 1
        raise ExportError(f"bone ending at {skel.joint_names[bad]!r} has zero length: no rotation can place it")
    offsets = skel.raw_offsets * lengths[:, None]
    for j, kids in enumerate(_children(parents)):
        if len(kids) >= 2:
            vectors = pos[:, kids] - pos[:, [j]]
            offsets[kids] = _branch_rest_offsets(offsets[kids], vectors, lengths[kids])
    bvh = skeleton_from_offsets(list(skel.joint_names), parents, offsets, config.rotation_order.upper())
    root_rot = tuple(f"{axis}rotation" for axis in config.root_rotation_order.upper())
    bvh.channels[0] = ("Xposition", "Yposition", "Zposition") + root_rot
    for e in range(skel.num_joints, bvh.num_joints):  # end sites continue their leaf's bone
        leaf = bvh.parents[e]
        bvh.offsets[e] = config.end_site_fraction * bvh.offsets[leaf]
    return bvh


def solve_local_rotations(joints_m: np.ndarray, bvh: BvhSkeleton, num_joints: int) -> np.ndarray:
    """(T, J, 3, 3) local rotations of the first `num_joints` BVH joints that place the children
    of every joint along the clip's bones (joints in metres, in the BVH skeleton's order)."""
    parents = bvh.parents[:num_joints]
    kids = _children(parents)
    T = joints_m.shape[0]
    world = np.empty((T, num_joints, 3, 3))
    local = np.empty_like(world)
    eye = np.broadcast_to(np.eye(3), (T, 3, 3))
    for j in range(num_joints):
        p = parents[j]
        base = world[:, p] if p >= 0 else eye
        if len(kids[j]) >= 2:
            world[:, j] = _kabsch(bvh.offsets[kids[j]], joints_m[:, kids[j]] - joints_m[:, [j]])
        elif len(kids[j]) == 1:
            c = kids[j][0]
            seen_from_parent = np.einsum("tji,tj->ti", base, joints_m[:, c] - joints_m[:, j])
            rest = np.broadcast_to(bvh.offsets[c], seen_from_parent.shape)
            world[:, j] = base @ quat_to_matrix(qbetween(rest, seen_from_parent))
        else:
            world[:, j] = base
        local[:, j] = np.swapaxes(base, -1, -2) @ world[:, j]
    return local


def _fk(bvh: BvhSkeleton, local: np.ndarray, root: np.ndarray, num_joints: int) -> np.ndarray:
    translations = np.broadcast_to(bvh.offsets[:num_joints], local.shape[:2] + (3,)).copy()
    translations[:, 0] = root
    return forward_kinematics(bvh.parents[:num_joints], local, translations)


def _scaled(bvh: BvhSkeleton, factor: float) -> BvhSkeleton:
    return BvhSkeleton(list(bvh.names), list(bvh.parents), bvh.offsets * factor, list(bvh.channels), list(bvh.end_site))


def export_bvh(
    path: str | Path, joints: np.ndarray, skeleton: str | Skeleton = "humanml3d", config: BvhExportConfig | None = None
) -> BvhExport:
    """Write joints (T, J, 3) in the skeleton's units as a BVH file; see the module docstring.

    Raises MotionShapeError / MotionValueError on bad joints, ExportError on bad options.
    """
    config = config or BvhExportConfig()
    skel, pos = _prepare(joints, skeleton)
    path = Path(path)
    if path.suffix.lower() != ".bvh":
        raise ExportError(f"a BVH file name must end in .bvh, got {path.name!r}")
    bvh = _fit_skeleton(pos, skel, config)
    J = skel.num_joints
    local = solve_local_rotations(pos, bvh, J)
    max_error = float(np.linalg.norm(_fk(bvh, local, pos[:, 0], J) - pos, axis=-1).max())
    frame_time = 1.0 / (config.fps or skel.fps)
    to_file = 1.0 / METRES_PER_UNIT[config.units]
    with warnings.catch_warnings():
        # Euler angles at gimbal lock are still exact; scipy only warns that they are not unique.
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        write_bvh(path, _scaled(bvh, to_file), local, pos[:, 0] * to_file, frame_time, precision=config.precision)
    return BvhExport(path, bvh, pos.shape[0], frame_time, config.units, max_error, local)


def read_bvh_joints(path: str | Path, skeleton: str | Skeleton = "humanml3d", units: str = "m") -> np.ndarray:
    """Joints (T, J, 3) in the skeleton's units and joint order, by FK of a BVH file written by
    `export_bvh` (or any file whose joints carry the skeleton's joint names) in `units`."""
    skel = get_skeleton(skeleton)
    if units not in METRES_PER_UNIT:
        raise ExportError(f"units must be one of {sorted(METRES_PER_UNIT)}, got {units!r}")
    clip = read_bvh(path)
    missing = [n for n in skel.joint_names if n not in clip.skeleton.names]
    if missing:
        raise ExportError(f"{path}: the BVH hierarchy lacks the {skel.name} joints {missing}")
    order = [clip.skeleton.index(n) for n in skel.joint_names]
    scale = METRES_PER_UNIT[units] / METRES_PER_UNIT[skel.units]
    return clip.joint_positions()[:, order] * scale
