"""BVH files: parse, forward kinematics and write, in numpy.

A small parser of our own: the PyPI parsers checked (bvh 0.3 is unmaintained since 2017; bvhio
pins exact versions of PyGLM and spatial-transform and builds one Python object per joint and
frame; pybvh only takes position channels on the root) do not fit rigs like Bandai Namco's,
where every joint carries six channels, nor vectorised FK.

Conventions (those of the common BVH exporters):
- A joint's rotation channels compose in the order listed: "Zrotation Xrotation Yrotation" gives
  the local matrix R = Rz @ Rx @ Ry acting on column vectors; angles in degrees.
- A joint's position channels *replace* the matching component of its OFFSET (components without
  a position channel keep the offset). Bandai Namco files give every joint position channels
  equal to its offset, and the hips' channels are absolute positions, so adding would be wrong.
- World: R_world[j] = R_world[parent] @ R_local[j];
  p_world[j] = p_world[parent] + R_world[parent] @ t_local[j].
- "End Site" blocks become joints of their own (named "<parent>_end", no channels), so FK
  returns their positions too.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

_ROTATION_CHANNELS = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_POSITION_CHANNELS = {"xposition": 0, "yposition": 1, "zposition": 2}


class BvhError(ValueError):
    """A BVH file that cannot be parsed; the message says where and why."""


@dataclass
class BvhSkeleton:
    """The hierarchy: joints in file order (a parent always comes before its children).

    channels[j] are the file's channel names of joint j (empty for end sites).
    """

    names: list[str]
    parents: list[int]
    offsets: np.ndarray  # (J, 3) float64, file units
    channels: list[tuple[str, ...]]
    end_site: list[bool] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.end_site:
            self.end_site = [False] * len(self.names)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def num_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"joint {name!r} not in the BVH hierarchy ({len(self.names)} joints)") from None

    def rotation_order(self, j: int) -> str:
        """Intrinsic axis order of joint j's rotation channels, e.g. 'ZXY' ('' without rotation)."""
        return "".join(_ROTATION_CHANNELS[c.lower()] for c in self.channels[j] if c.lower() in _ROTATION_CHANNELS)


@dataclass
class BvhClip:
    skeleton: BvhSkeleton
    frame_time: float
    motion: np.ndarray  # (T, C) float64 channel values in file order

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def local_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame local rotations (T, J, 3, 3) and translations (T, J, 3) from the channels."""
        sk = self.skeleton
        T, J = self.num_frames, sk.num_joints
        rotations = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
        translations = np.broadcast_to(sk.offsets, (T, J, 3)).copy()
        col = 0
        for j, chans in enumerate(sk.channels):
            values = self.motion[:, col : col + len(chans)]
            col += len(chans)
            rot_cols = [i for i, c in enumerate(chans) if c.lower() in _ROTATION_CHANNELS]
            for i, c in enumerate(chans):
                axis = _POSITION_CHANNELS.get(c.lower())
                if axis is not None:
                    translations[:, j, axis] = values[:, i]
            if rot_cols:
                order = sk.rotation_order(j)
                try:
                    rotations[:, j] = Rotation.from_euler(order, values[:, rot_cols], degrees=True).as_matrix()
                except ValueError as err:  # e.g. an axis listed twice in a row ("XX")
                    raise BvhError(f"joint {sk.names[j]!r}: rotation channels {order!r} unusable: {err}") from None
        return rotations, translations

    def joint_positions(self) -> np.ndarray:
        """World positions (T, J, 3) of every joint, end sites included, in file units."""
        rotations, translations = self.local_transforms()
        return forward_kinematics(self.skeleton.parents, rotations, translations)


def forward_kinematics(parents: list[int], rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """World joint positions (T, J, 3) from local rotations (T, J, 3, 3) and translations (T, J, 3).

    Vectorised over frames; joints are visited in order, so parents must precede children.
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.asarray(translations, dtype=np.float64)
    T, J = rotations.shape[:2]
    world_rot = np.empty((T, J, 3, 3))
    world_pos = np.empty((T, J, 3))
    for j, p in enumerate(parents):
        if p < 0:
            world_rot[:, j] = rotations[:, j]
            world_pos[:, j] = translations[:, j]
            continue
        if p >= j:
            raise BvhError(f"joint {j} has parent {p}; parents must come before their children")
        world_rot[:, j] = world_rot[:, p] @ rotations[:, j]
        world_pos[:, j] = world_pos[:, p] + np.einsum("tab,tb->ta", world_rot[:, p], translations[:, j])
    return world_pos


_TOKEN = re.compile(r"\S+")


def parse_bvh(text: str, name: str = "<string>") -> BvhClip:
    """Parse the text of a BVH file. Raises BvhError with the reason on malformed input."""
    parts = re.split(r"^\s*MOTION\s*$", text, maxsplit=1, flags=re.MULTILINE)
    if len(parts) != 2:
        raise BvhError(f"{name}: no MOTION section")
    head, motion_text = parts
    skeleton = _parse_hierarchy(_TOKEN.findall(head), name)
    frames_match = re.search(r"Frames:\s*(\d+)", motion_text)
    time_match = re.search(r"Frame\s+Time:\s*([-+0-9.eE]+)", motion_text)
    if not frames_match or not time_match:
        raise BvhError(f"{name}: MOTION section lacks 'Frames:' or 'Frame Time:'")
    num_frames = int(frames_match.group(1))
    try:
        frame_time = float(time_match.group(1))
    except ValueError:
        raise BvhError(f"{name}: bad frame time {time_match.group(1)!r}") from None
    if not frame_time > 0:
        raise BvhError(f"{name}: frame time must be positive, got {frame_time}")
    body = motion_text[time_match.end() :]
    try:
        values = np.array(body.split(), dtype=np.float64)
    except ValueError as err:
        raise BvhError(f"{name}: non-numeric value in the motion data ({err})") from None
    C = skeleton.num_channels
    if values.size < num_frames * C:
        raise BvhError(f"{name}: truncated motion data: {values.size} values for {num_frames} frames x {C} channels")
    if values.size != num_frames * C:
        raise BvhError(f"{name}: {values.size} motion values do not match {num_frames} frames x {C} channels")
    return BvhClip(skeleton=skeleton, frame_time=frame_time, motion=values.reshape(num_frames, C))


def read_bvh(path: str | Path) -> BvhClip:
    """Read a BVH file (UTF-8 or Latin-1 text). Raises BvhError or OSError."""
    raw = Path(path).read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")  # joint names of some exporters; numbers are ASCII anyway
    return parse_bvh(text, name=str(path))


def _parse_hierarchy(tokens: list[str], name: str) -> BvhSkeleton:
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_site: list[bool] = []
    stack: list[int] = []  # open joints, innermost last
    pending: int | None = None  # joint declared, waiting for its "{"
    i = 0

    def need(k: int) -> list[str]:
        if i + k > len(tokens):
            raise BvhError(f"{name}: hierarchy ends early after {tokens[i - 1]!r}")
        return tokens[i : i + k]

    while i < len(tokens):
        tok = tokens[i]
        key = tok.upper()
        if key == "HIERARCHY":
            i += 1
        elif key in ("ROOT", "JOINT"):
            (joint_name,) = need(2)[1:]
            if key == "ROOT" and stack:
                raise BvhError(f"{name}: ROOT {joint_name!r} inside another joint")
            if key == "JOINT" and not stack:
                raise BvhError(f"{name}: JOINT {joint_name!r} outside any ROOT")
            pending = _add_joint(names, parents, offsets, channels, end_site, joint_name, stack, False)
            i += 2
        elif key == "END":
            site = need(2)[1]
            if site.upper() != "SITE" or not stack:
                raise BvhError(f"{name}: misplaced 'End {site}'")
            pending = _add_joint(names, parents, offsets, channels, end_site, f"{names[stack[-1]]}_end", stack, True)
            i += 2
        elif tok == "{":
            if pending is None:
                raise BvhError(f"{name}: '{{' without a joint")
            stack.append(pending)
            pending = None
            i += 1
        elif tok == "}":
            if not stack:
                raise BvhError(f"{name}: unbalanced '}}'")
            stack.pop()
            i += 1
        elif key == "OFFSET":
            if not stack:
                raise BvhError(f"{name}: OFFSET outside a joint")
            try:
                offsets[stack[-1]] = [float(v) for v in need(4)[1:]]
            except ValueError:
                raise BvhError(f"{name}: bad OFFSET of {names[stack[-1]]!r}: {tokens[i + 1 : i + 4]}") from None
            i += 4
        elif key == "CHANNELS":
            if not stack or end_site[stack[-1]]:
                raise BvhError(f"{name}: CHANNELS outside a joint")
            try:
                count = int(need(2)[1])
            except ValueError:
                raise BvhError(f"{name}: bad channel count {tokens[i + 1]!r}") from None
            chans = tuple(need(2 + count)[2:])
            unknown = [c for c in chans if c.lower() not in _ROTATION_CHANNELS and c.lower() not in _POSITION_CHANNELS]
            if unknown:
                raise BvhError(f"{name}: unknown channels {unknown} on {names[stack[-1]]!r}")
            channels[stack[-1]] = chans
            i += 2 + count
        else:
            raise BvhError(f"{name}: unexpected token {tok!r} in the hierarchy")
    if stack or pending is not None:
        raise BvhError(f"{name}: hierarchy has unclosed joints")
    if not names:
        raise BvhError(f"{name}: no joints in the hierarchy")
    return BvhSkeleton(names, parents, np.array(offsets), channels, end_site)


def _add_joint(names, parents, offsets, channels, end_site, joint_name, stack, is_end) -> int:
    names.append(joint_name)
    parents.append(stack[-1] if stack else -1)
    offsets.append([0.0, 0.0, 0.0])
    channels.append(())
    end_site.append(is_end)
    return len(names) - 1


def skeleton_from_offsets(
    names: list[str],
    parents: list[int],
    offsets: np.ndarray,
    rotation_order: str = "ZYX",
    end_sites: bool = True,
) -> BvhSkeleton:
    """A writable hierarchy: root with 6 channels, other joints with 3 rotation channels.

    With end_sites, every leaf gets a zero-length end site (BVH readers expect one on leaves).
    """
    rot = tuple(f"{axis}rotation" for axis in rotation_order.upper())
    chans = [("Xposition", "Yposition", "Zposition") + rot if p < 0 else rot for p in parents]
    names, parents, flags = list(names), list(parents), [False] * len(names)
    offs = [np.asarray(o, dtype=np.float64) for o in offsets]
    if end_sites:
        leaves = [j for j in range(len(names)) if j not in parents]
        for j in leaves:
            names.append(f"{names[j]}_end")
            parents.append(j)
            offs.append(np.zeros(3))
            chans.append(())
            flags.append(True)
    return BvhSkeleton(names, parents, np.array(offs), chans, flags)


def write_bvh(
    path: str | Path,
    skeleton: BvhSkeleton,
    rotations: np.ndarray,
    root_positions: np.ndarray,
    frame_time: float,
    translations: np.ndarray | None = None,
    precision: int = 6,
) -> None:
    """Write a BVH file.

    rotations: (T, J, 3, 3) local rotation matrices, or (T, J, 4) quaternions (w, x, y, z), either
    for every joint of the skeleton (end-site rows are ignored) or for its joints without the end
    sites, in skeleton order. root_positions: (T, 3). Non-root joints with position channels take
    them from translations (T, J, 3) when given, else their offset.
    The file lists joints depth-first, and read_bvh returns them in file order: map them back by
    name (BvhSkeleton.index) when the skeleton was not in depth-first order.
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    T, J = rotations.shape[:2]
    if rotations.shape[2:] == (4,):
        xyzw = rotations.reshape(-1, 4)[:, [1, 2, 3, 0]]  # scipy wants the scalar last
        rotations = Rotation.from_quat(xyzw).as_matrix().reshape(T, J, 3, 3)
    elif rotations.shape[2:] != (3, 3):
        raise ValueError(f"rotations must be (T, J, 3, 3) or (T, J, 4), got {rotations.shape}")
    joints = [j for j in range(skeleton.num_joints) if not skeleton.end_site[j]]
    if len(joints) == J and skeleton.num_joints != J:
        full = np.broadcast_to(np.eye(3), (T, skeleton.num_joints, 3, 3)).copy()
        full[:, joints] = rotations
        rotations = full
    elif skeleton.num_joints != J:
        raise ValueError(
            f"rotations cover {J} joints, the skeleton has {skeleton.num_joints} ({len(joints)} without end sites)"
        )
    root_positions = np.asarray(root_positions, dtype=np.float64).reshape(T, 3)
    columns = []
    for j in _depth_first(skeleton):  # a file's motion columns follow its hierarchy's order
        chans = skeleton.channels[j]
        if not chans:
            continue
        order = skeleton.rotation_order(j)
        angles = Rotation.from_matrix(rotations[:, j]).as_euler(order, degrees=True) if order else np.zeros((T, 0))
        if skeleton.parents[j] < 0:
            position = root_positions
        elif translations is not None:
            position = np.asarray(translations, dtype=np.float64)[:, j]
        else:
            position = np.broadcast_to(skeleton.offsets[j], (T, 3))
        rot_i = 0
        for c in chans:
            axis = _POSITION_CHANNELS.get(c.lower())
            if axis is not None:
                columns.append(position[:, axis])
            else:
                columns.append(angles[:, rot_i])
                rot_i += 1
    motion = np.stack(columns, axis=1) if columns else np.zeros((T, 0))
    lines = ["HIERARCHY"]
    _write_joint(lines, skeleton, skeleton.parents.index(-1), 0)
    lines += ["MOTION", f"Frames: {T}", f"Frame Time: {frame_time:.8f}"]
    fmt = f"%.{precision}f"
    lines += [" ".join(fmt % v for v in row) for row in motion]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def _depth_first(sk: BvhSkeleton) -> list[int]:
    roots = [j for j, p in enumerate(sk.parents) if p < 0]
    if len(roots) != 1:
        raise ValueError(f"a BVH file has one root; the skeleton has {len(roots)}")
    order, stack = [], roots
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed([c for c, p in enumerate(sk.parents) if p == j]))
    return order


def _write_joint(lines: list[str], sk: BvhSkeleton, j: int, depth: int) -> None:
    pad = "  " * depth
    off = " ".join(f"{v:.6f}" for v in sk.offsets[j])
    if sk.end_site[j]:
        lines += [f"{pad}End Site", f"{pad}{{", f"{pad}  OFFSET {off}", f"{pad}}}"]
        return
    lines.append(f"{pad}{'ROOT' if sk.parents[j] < 0 else 'JOINT'} {sk.names[j]}")
    lines += [f"{pad}{{", f"{pad}  OFFSET {off}"]
    if sk.channels[j]:
        lines.append(f"{pad}  CHANNELS {len(sk.channels[j])} {' '.join(sk.channels[j])}")
    for child in (c for c, p in enumerate(sk.parents) if p == j):
        _write_joint(lines, sk, child, depth + 1)
    lines.append(f"{pad}}}")
