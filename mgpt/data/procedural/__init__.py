"""Built-in procedural dataset: kinematically plausible 22-joint motions with captions.

Joint-angle curves of action families (walk, run, jump, wave, kick, ...) go through forward
kinematics over the HumanML3D target skeleton and are written in the HumanML3D folder layout.
"""

from mgpt.data.procedural.actions import FAMILIES, FAMILY_NAMES, GROUND_BOUND
from mgpt.data.procedural.generator import (
    MotionPlan,
    ProceduralConfig,
    ProceduralConfigError,
    plan_joints,
    plan_motion,
    split_ids,
)
from mgpt.data.procedural.writer import (
    ProceduralBuildError,
    build_folder,
    caption_to_line,
    iter_records,
    make_record,
)

__all__ = [
    "FAMILIES",
    "FAMILY_NAMES",
    "GROUND_BOUND",
    "MotionPlan",
    "ProceduralBuildError",
    "ProceduralConfig",
    "ProceduralConfigError",
    "build_folder",
    "caption_to_line",
    "iter_records",
    "make_record",
    "plan_joints",
    "plan_motion",
    "split_ids",
]
