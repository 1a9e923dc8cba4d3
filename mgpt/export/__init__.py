"""Files for animation tools and people: features / joints `.npy` and BVH with rotations."""

from mgpt.export.bvh_export import (
    BvhExport,
    BvhExportConfig,
    export_bvh,
    fit_bvh_skeleton,
    read_bvh_joints,
    solve_local_rotations,
)
from mgpt.export.errors import ExportError
from mgpt.export.files import FORMATS, ExportedMotion, export_motion, save_features, save_joints

__all__ = [
    "FORMATS",
    "BvhExport",
    "BvhExportConfig",
    "ExportError",
    "ExportedMotion",
    "export_bvh",
    "export_motion",
    "fit_bvh_skeleton",
    "read_bvh_joints",
    "save_features",
    "save_joints",
    "solve_local_rotations",
]
