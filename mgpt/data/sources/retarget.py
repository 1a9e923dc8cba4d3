"""Joint maps: from the joints of a BVH rig to the 22 SMPL joints of HumanML3D.

A map (JSON, shipped ones in rigs/) names, for every target joint, either one source joint or
{"along": [source joints...], "at": f}: the point at fraction f of the arc length of that chain
of source joints, measured in every frame (so it follows the motion, and stays on the body even
when the chain bends). That is how joints the rig lacks (e.g. SMPL's spine1/spine2) are made.
Source names match exactly or without a namespace prefix ("mixamorig:Hips" matches "Hips").
The map also states the rig's units ("m", "cm", "mm") and up axis ("y" or "z").
Only positions are mapped: the feature code's inverse kinematics re-derives rotations on the
target skeleton, so bone lengths and rest poses of the rig do not matter, only directions.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mgpt.data.sources.common import UNIT_SCALE, SourceConfigError, guess_units, to_y_up
from mgpt.motion.skeleton import get_skeleton

RIGS_DIR = Path(__file__).with_name("rigs")
AUTO_RIG = "auto"  # pick, per file, the shipped map whose joints the rig has


@dataclass
class JointMap:
    name: str
    joints: dict[str, str | dict]  # target joint name -> source joint name or {"along", "at"}
    units: str = "auto"
    up_axis: str = "y"
    description: str = ""
    target: str = "humanml3d"
    source_joints: set[str] = field(init=False)

    def __post_init__(self) -> None:
        target_names = get_skeleton(self.target).joint_names
        absent = [n for n in target_names if n not in self.joints]
        unknown = [n for n in self.joints if n not in target_names]
        if absent or unknown:
            raise SourceConfigError(f"joint map {self.name!r}: target joints missing {absent}, unknown {unknown}")
        names: set[str] = set()
        for target, spec in self.joints.items():
            if isinstance(spec, str):
                names.add(spec)
            elif isinstance(spec, dict) and len(spec.get("along", [])) >= 2 and 0.0 <= float(spec.get("at", -1)) <= 1.0:
                names.update(spec["along"])
            else:
                raise SourceConfigError(f"joint map {self.name!r}: bad entry for {target!r}: {spec!r}")
        self.source_joints = names
        if self.units not in (*UNIT_SCALE, "auto") or self.up_axis not in ("y", "z", "auto"):
            raise SourceConfigError(f"joint map {self.name!r}: bad units {self.units!r} or up_axis {self.up_axis!r}")

    @classmethod
    def load(cls, name_or_path: str | Path) -> JointMap:
        """A shipped map by name ("bandai_namco") or a JSON file of the same form."""
        path = Path(name_or_path)
        if not path.suffix:
            path = RIGS_DIR / f"{name_or_path}.json"
        if not path.is_file():
            shipped = sorted(p.stem for p in RIGS_DIR.glob("*.json"))
            raise SourceConfigError(f"joint map {name_or_path!r} not found (shipped: {shipped})")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            return cls(
                name=data.get("name", path.stem),
                joints=data["joints"],
                units=data.get("units", "auto"),
                up_axis=data.get("up_axis", "y"),
                description=data.get("description", ""),
                target=data.get("target", "humanml3d"),
            )
        except (KeyError, TypeError, json.JSONDecodeError) as err:
            raise SourceConfigError(f"joint map {path} is malformed: {err}") from None

    @classmethod
    def shipped(cls) -> list[JointMap]:
        """Every map in rigs/, by name."""
        return [cls.load(path) for path in sorted(RIGS_DIR.glob("*.json"))]

    def missing_in(self, names: list[str]) -> list[str]:
        """Source joints the map needs that a rig with these joint names lacks."""
        return sorted(self.source_joints - set(_name_index(names)))

    def apply(self, positions: np.ndarray, names: list[str]) -> np.ndarray:
        """(T, J_src, 3) source positions -> (T, 22, 3) target positions (same units and axes)."""
        index = _name_index(names)
        out = []
        for target in get_skeleton(self.target).joint_names:
            spec = self.joints[target]
            if isinstance(spec, str):
                out.append(positions[:, index[spec]])
            else:
                chain = positions[:, [index[n] for n in spec["along"]]]
                out.append(point_along(chain, float(spec["at"])))
        return np.stack(out, axis=1)


def _name_index(names: list[str]) -> dict[str, int]:
    """Joint index by name; a namespaced name ("mixamorig:Hips") also answers to its last part,
    since exporters vary the namespace of the same rig."""
    index = {n: i for i, n in enumerate(names)}
    for i, n in enumerate(names):
        index.setdefault(n.rsplit(":", 1)[-1], i)
    return index


def point_along(chain: np.ndarray, fraction: float) -> np.ndarray:
    """Per frame, the point at `fraction` of the arc length of the polyline chain (T, K, 3)."""
    seg = np.linalg.norm(np.diff(chain, axis=1), axis=-1)  # (T, K-1)
    cum = np.concatenate([np.zeros((seg.shape[0], 1)), np.cumsum(seg, axis=1)], axis=1)
    goal = fraction * cum[:, -1:]
    k = np.clip((cum[:, 1:] < goal).sum(axis=1), 0, seg.shape[1] - 1)  # segment holding the goal
    rows = np.arange(chain.shape[0])
    w = np.where(seg[rows, k] > 0, (goal[:, 0] - cum[rows, k]) / np.maximum(seg[rows, k], 1e-12), 0.0)
    return chain[rows, k] + w[:, None] * (chain[rows, k + 1] - chain[rows, k])


def to_metres_y_up(joints: np.ndarray, units: str, up_axis: str) -> tuple[np.ndarray, str, str]:
    """Mapped target joints (T, 22, 3) -> Y-up metres; 'auto' picks units / up axis from frame 0.

    Auto up axis: the axis along which pelvis -> head points most. Auto units: the hip height
    (pelvis above the lowest joint) read as metres, centimetres or millimetres (guess_units).
    Returns the joints and the units and up axis used.
    """
    skel = get_skeleton("humanml3d")
    pelvis, head = 0, skel.joint_names.index("head")
    if up_axis == "auto":
        up_vec = joints[0, head] - joints[0, pelvis]
        up_axis = "z" if abs(up_vec[2]) > abs(up_vec[1]) else "y"
    joints = to_y_up(joints, up_axis)
    if units == "auto":
        units = guess_units(float(joints[0, pelvis, 1] - joints[0, :, 1].min()))
    return joints * UNIT_SCALE[units], units, up_axis


def fitting_map(maps: list[JointMap], names: list[str]) -> JointMap | None:
    """The first of `maps` that needs no joint a rig with these joint names lacks, or None.

    The shipped rigs name their joints differently (Bandai's "UpperLeg_L", Mixamo's "LeftUpLeg"),
    so a real file fits one of them at most (one carrying both sets of names gets the first by
    name); a file that fits none gets each map's missing joints in its rejection (`missing_report`)."""
    return next((m for m in maps if not m.missing_in(names)), None)


def missing_report(maps: list[JointMap], names: list[str], shown: int = 4) -> str:
    """'bandai_namco lacks [...]; mixamo lacks [...]' (the first `shown` joints of each)."""
    parts = []
    for m in maps:
        missing = m.missing_in(names)
        more = f" and {len(missing) - shown} more" if len(missing) > shown else ""
        parts.append(f"{m.name} lacks {missing[:shown]}{more}")
    return "; ".join(parts)
