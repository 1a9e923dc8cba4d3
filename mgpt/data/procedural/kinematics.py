"""Forward kinematics of joint-angle curves over the 22-joint HumanML3D target skeleton.

A motion is described by `PoseCurves`: one angle curve (radians, shape (T,)) per anatomical
degree of freedom, a heading (yaw) curve, a body-frame root velocity and a vertical lift for
flight phases. `curves_to_joints` turns them into joint positions (T, 22, 3):

1. every joint gets a local rotation built from its angle curves (vectorised over time);
2. forward kinematics over the fixed target offsets (so bone lengths are constant by
   construction);
3. the root is lowered per frame until the lowest foot joint touches y = 0, then the lift is
   added (jumps leave the floor only where the action asks for it); on the ground the root
   travels so that the lowest foot stays planted.

Conventions (checked against the real clip 000000, "kicks with his left leg", whose joint 7
moves): Y is up, the body faces +Z at frame 0 and +X is the body's left. Positive yaw turns
the body toward +X, i.e. to its left.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mgpt.motion.skeleton import HUMANML3D, get_skeleton

NUM_JOINTS = 22
FPS = HUMANML3D.fps
# Parents of the HumanML3D skeleton (joint order of docs/motion-format.md); used when the offsets come alone.
PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
FOOT_JOINTS = (7, 8, 10, 11)
LEFT_WRIST, RIGHT_WRIST = 20, 21
PLANT_MARGIN = 0.01  # metres another foot joint must sink below the planted one to take over

# Constant rest adjustments. The target offsets hang the collar->shoulder bone straight down,
# point the head bone forward and the foot bone level; these angles give a natural stance.
_COLLAR_OUT = np.deg2rad(140.0)  # collar->shoulder bone up and outward
_NECK_UP = np.deg2rad(-62.0)  # neck->head bone mostly upward, slightly forward
_ANKLE_TOE_DOWN = np.deg2rad(15.0)  # foot bone slightly downward

# Per-side degrees of freedom; `PoseCurves.side[name]` holds the left and right curves.
SIDE_CHANNELS = (
    "hip_flex",  # thigh forward (+) / backward (-)
    "hip_abd",  # thigh outward, away from the body's midline
    "knee",  # knee bend (shin backward)
    "ankle",  # toe down (+)
    "shoulder_flex",  # arm forward and up (+), 180 deg = overhead
    "shoulder_abd",  # arm outward and up in the frontal plane, 180 deg = overhead
    "shoulder_horiz",  # arm toward the midline about the vertical axis (clap, cross)
    "elbow",  # forearm bend (+)
    "elbow_swing",  # forearm outward in the upper arm's frontal plane (hand waving)
)
CENTER_CHANNELS = (
    "spine_flex",  # forward bend, spread over the three spine joints
    "spine_side",  # lateral bend toward the body's left (+)
    "spine_twist",  # upper-body twist toward the body's left (+)
    "head_nod",  # head down (+)
)


class KinematicsError(ValueError):
    """The curves or offsets handed to the forward kinematics are inconsistent."""


@dataclass
class PoseCurves:
    """Angle curves of one motion, all of length T (radians, metres, metres/second)."""

    num_frames: int
    center: dict[str, np.ndarray] = field(default_factory=dict)
    # side[channel] has shape (2, T): row 0 is the body's left, row 1 its right.
    side: dict[str, np.ndarray] = field(default_factory=dict)
    yaw: np.ndarray | None = None  # heading, positive = toward the body's left
    # (T, 2) root velocity (left, forward) in the body frame; used only while airborne (lift > 0),
    # on the ground the planted foot drives the root (see `root_path`).
    velocity: np.ndarray | None = None
    lift: np.ndarray | None = None  # (T,) extra root height above the ground contact (flight)
    # (T,) which leg bears the weight: 0 left, 1 right, NaN = whichever foot is lowest.
    stance: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = self.num_frames
        for name in CENTER_CHANNELS:
            self.center.setdefault(name, np.zeros(t))
        for name in SIDE_CHANNELS:
            self.side.setdefault(name, np.zeros((2, t)))
        if self.yaw is None:
            self.yaw = np.zeros(t)
        if self.velocity is None:
            self.velocity = np.zeros((t, 2))
        if self.lift is None:
            self.lift = np.zeros(t)
        if self.stance is None:
            self.stance = np.full(t, np.nan)
        unknown = (set(self.center) - set(CENTER_CHANNELS)) | (set(self.side) - set(SIDE_CHANNELS))
        if unknown:
            raise KinematicsError(f"unknown pose channels {sorted(unknown)}")


def rot_x(a: np.ndarray) -> np.ndarray:
    """Rotation matrices about X for angles a (...,) -> (..., 3, 3)."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(*np.shape(a), 3, 3)


def rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(*np.shape(a), 3, 3)


def rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(*np.shape(a), 3, 3)


def local_rotations(curves: PoseCurves) -> np.ndarray:
    """Local rotation of every joint (T, 22, 3, 3); joint j's rotation turns the bones to its children."""
    t = curves.num_frames
    rots = np.broadcast_to(np.eye(3), (t, NUM_JOINTS, 3, 3)).copy()
    c, s = curves.center, curves.side
    rots[:, 0] = rot_y(curves.yaw)
    spine = rot_y(c["spine_twist"] / 3) @ rot_z(-c["spine_side"] / 3) @ rot_x(c["spine_flex"] / 3)
    rots[:, 3] = rots[:, 6] = rots[:, 9] = spine
    rots[:, 12] = rot_x(_NECK_UP + c["head_nod"])
    # Mirror sign: abduction and horizontal motions point to +X on the left, -X on the right.
    for k, sign in ((0, 1.0), (1, -1.0)):
        hip, knee, ankle = (1, 4, 7) if k == 0 else (2, 5, 8)
        collar, shoulder, elbow = (13, 16, 18) if k == 0 else (14, 17, 19)
        rots[:, hip] = rot_z(sign * s["hip_abd"][k]) @ rot_x(-s["hip_flex"][k])
        rots[:, knee] = rot_x(s["knee"][k])
        rots[:, ankle] = rot_x(_ANKLE_TOE_DOWN + s["ankle"][k])
        rots[:, collar] = rot_z(np.full(t, sign * _COLLAR_OUT))
        # The shoulder first undoes the collar's rest turn so its angles act in the torso frame.
        rots[:, shoulder] = (
            rot_z(np.full(t, -sign * _COLLAR_OUT))
            @ rot_y(-sign * s["shoulder_horiz"][k])
            @ rot_z(sign * s["shoulder_abd"][k])
            @ rot_x(-s["shoulder_flex"][k])
        )
        rots[:, elbow] = rot_z(sign * s["elbow_swing"][k]) @ rot_x(-s["elbow"][k])
    return rots


def forward_kinematics(
    local_rots: np.ndarray, offsets: np.ndarray, parents: tuple[int, ...] | list[int] = PARENTS
) -> np.ndarray:
    """Joint positions (T, J, 3) relative to the root, from local rotations and bone offsets."""
    t, j = local_rots.shape[:2]
    offsets = np.asarray(offsets, dtype=np.float64)
    if offsets.shape != (j, 3) or len(parents) != j:
        raise KinematicsError(f"offsets {offsets.shape} / parents {len(parents)} do not match {j} joints")
    glob = np.empty_like(local_rots)
    pos = np.zeros((t, j, 3))
    glob[:, 0] = local_rots[:, 0]
    for i in range(1, j):
        p = parents[i]
        if not 0 <= p < i:
            raise KinematicsError(f"joint {i} has parent {p}; parents must precede their children")
        pos[:, i] = pos[:, p] + glob[:, p] @ offsets[i]
        glob[:, i] = glob[:, p] @ local_rots[:, i]
    return pos


def planted_feet(rel: np.ndarray, stance: np.ndarray, margin: float = PLANT_MARGIN) -> np.ndarray:
    """Joint index (T,) of the foot joint bearing weight in each frame.

    Where the action names the stance leg, its lower joint (ankle or toe). Elsewhere the lowest
    foot joint, with hysteresis: the planted joint changes only when another one gets `margin`
    lower, so a foot coming down beside the planted one does not drag the body.
    """
    heights = rel[:, FOOT_JOINTS, 1]  # columns: left ankle, right ankle, left toe, right toe
    by_leg = np.where(heights[:, 0] <= heights[:, 2], 0, 2), np.where(heights[:, 1] <= heights[:, 3], 1, 3)
    lowest = heights.argmin(axis=1)
    current = int(lowest[0])
    out = np.empty(len(heights), dtype=np.int64)
    for t in range(len(heights)):
        if not np.isnan(stance[t]):
            current = int(by_leg[int(stance[t])][t])
        elif heights[t, lowest[t]] < heights[t, current] - margin:
            current = int(lowest[t])
        out[t] = current
    return np.asarray(FOOT_JOINTS)[out]


def root_path(curves: PoseCurves, rel: np.ndarray) -> np.ndarray:
    """Root X/Z per frame (T, 2).

    On the ground the root moves so that the lowest foot joint stays where it is (no foot
    sliding: walking, stepping and squatting move the body, not the planted foot); in the air
    it follows the body-frame velocity turned by the heading.
    """
    left, fwd = curves.velocity[:, 0], curves.velocity[:, 1]
    cy, sy = np.cos(curves.yaw), np.sin(curves.yaw)
    # Body left (+X at yaw 0) is (cos, -sin) in (x, z); body forward (+Z) is (sin, cos).
    scripted = np.stack([left * cy + fwd * sy, -left * sy + fwd * cy], axis=-1)[:-1] / FPS
    planted = planted_feet(rel, curves.stance)[:-1]
    frames = np.arange(len(planted))
    locked = -(rel[frames + 1, planted][:, [0, 2]] - rel[frames, planted][:, [0, 2]])
    grounded = ((curves.lift[:-1] <= 0) & (curves.lift[1:] <= 0))[:, None]
    path = np.zeros((curves.num_frames, 2))
    path[1:] = np.cumsum(np.where(grounded, locked, scripted), axis=0)
    return path


def curves_to_joints(curves: PoseCurves, offsets: np.ndarray) -> np.ndarray:
    """World joint positions (T, 22, 3) with ground contact per frame plus the curves' lift."""
    rel = forward_kinematics(local_rotations(curves), offsets)
    ground = -rel[:, FOOT_JOINTS, 1].min(axis=1)
    xz = root_path(curves, rel)
    root = np.stack([xz[:, 0], ground + curves.lift, xz[:, 1]], axis=-1)
    return rel + root[:, None, :]


def target_offsets() -> np.ndarray:
    """Bone vectors (22, 3) of the canonical HumanML3D target skeleton from `mgpt.motion`."""
    skel = get_skeleton("humanml3d")
    if tuple(skel.parents) != PARENTS:
        raise KinematicsError(f"humanml3d parents {skel.parents} differ from {PARENTS}")
    return np.asarray(skel.target_offsets, dtype=np.float64)
