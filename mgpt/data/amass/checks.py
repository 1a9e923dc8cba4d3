"""Validate built motions and write the build report (JSON + markdown).

Every clip the plan read ends up written or rejected with a reason (read = written + rejected
per sub-dataset). Written motions are then checked: shapes, finite values, constant bone
lengths, and length in the configured frame range (HumanML3D reports out-of-range lengths; it
does not drop or split them, and neither does this build).
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mgpt.motion.skeleton import get_skeleton

from .engine import UnitResult

REPORT_NAME = "build_report"


@dataclass
class SubdatasetCounts:
    read: int = 0  # clips planned (index rows, windows, whole sequences)
    written: int = 0  # clips written (their mirrors are extra files, not extra reads)
    resumed: int = 0  # written clips verified from an earlier run, not recomputed
    rejected: dict[str, int] = field(default_factory=dict)
    missing_text: int = 0


@dataclass
class BuildReport:
    mode: str  # "index" (HumanML3D) or "subset"
    mirror: bool = True
    subdatasets: dict[str, SubdatasetCounts] = field(default_factory=dict)
    written: list[dict] = field(default_factory=list)  # {"id", "frames", "subdataset"}
    rejections: list[dict] = field(default_factory=list)
    missing_split_ids: dict[str, int] = field(default_factory=dict)
    unmatched_captions: int = 0  # subset mode: captioned sequences the AMASS folder lacks
    stats_over: str = ""
    checks: dict = field(default_factory=dict)

    def add(self, result: UnitResult) -> None:
        counts = self.subdatasets.setdefault(result.subdataset, SubdatasetCounts())
        counts.read += result.clips_read
        counts.written += len(result.written)
        counts.resumed += len(result.written) if result.resumed else 0
        counts.missing_text += len(result.missing_text)
        for rejection in result.rejected:
            counts.rejected[rejection["reason"]] = counts.rejected.get(rejection["reason"], 0) + 1
            self.rejections.append({**rejection, "subdataset": result.subdataset})
        for item in result.written:
            self.written.append({"id": item["id"], "frames": item["frames"], "subdataset": result.subdataset})

    def written_ids(self) -> list[str]:
        return list(self.subdataset_of_ids())

    def subdataset_of_ids(self) -> dict[str, str]:
        """Every written motion id (mirrors included) -> its sub-dataset."""
        ids = {}
        for item in self.written:
            ids[item["id"]] = item["subdataset"]
            if self.mirror:
                ids[f"M{item['id']}"] = item["subdataset"]
        return ids

    def totals(self) -> dict:
        rejected = Counter()
        for counts in self.subdatasets.values():
            rejected.update(counts.rejected)
        read = sum(c.read for c in self.subdatasets.values())
        written = sum(c.written for c in self.subdatasets.values())
        return {
            "read": read,
            "written": written,
            "rejected": dict(rejected),
            "resumed": sum(c.resumed for c in self.subdatasets.values()),
            "motion_files": len(self.subdataset_of_ids()),
            "accounted": read == written + sum(rejected.values()),
        }

    def to_dict(self) -> dict:
        return {
            "mode": self.mode,
            "totals": self.totals(),
            "subdatasets": {k: asdict(v) for k, v in sorted(self.subdatasets.items())},
            "missing_split_ids": self.missing_split_ids,
            "unmatched_captions": self.unmatched_captions,
            "stats_over": self.stats_over,
            "checks": self.checks,
            "rejections": self.rejections,
        }


def bone_length_std(joints: np.ndarray, parents: list[int]) -> float:
    """Largest std over frames of any bone's length (0 for a rigid skeleton)."""
    children = [j for j, p in enumerate(parents) if p >= 0]
    bones = joints[:, children] - joints[:, [parents[j] for j in children]]
    return float(np.linalg.norm(bones, axis=-1).std(axis=0).max()) if len(joints) else 0.0


def _check_one(out: Path, motion_id: str, parents: list[int], lo: int, hi: int, tol: float) -> list[str]:
    try:
        features = np.load(out / "new_joint_vecs" / f"{motion_id}.npy", allow_pickle=False)
        joints = np.load(out / "new_joints" / f"{motion_id}.npy", allow_pickle=False)
    except (OSError, ValueError) as err:
        return [f"unreadable: {err}"]
    if features.ndim != 2 or joints.shape != (features.shape[0], len(parents), 3):
        return [f"bad_shape: features {features.shape}, joints {joints.shape}"]
    if not (np.isfinite(features).all() and np.isfinite(joints).all()):
        return ["non_finite"]
    problems = []
    spread = bone_length_std(joints, parents)
    if spread > tol:
        problems.append(f"bone_length_varies: std {spread:.2e} > {tol:.0e}")
    if features.shape[0] < lo:
        problems.append(f"too_short: {features.shape[0]} < {lo} frames")
    if features.shape[0] > hi:
        problems.append(f"too_long: {features.shape[0]} > {hi} frames")
    return problems


def check_outputs(
    out: str | Path, ids: dict[str, str], min_frames: int, max_frames: int, bone_tol: float, skeleton: str = "humanml3d"
) -> dict:
    """Check every written motion; counts per problem kind and per sub-dataset, and the list."""
    parents = list(get_skeleton(skeleton).parents)
    per_kind: Counter = Counter()
    per_subdataset: dict[str, Counter] = defaultdict(Counter)
    issues = []
    for motion_id, subdataset in sorted(ids.items()):
        problems = _check_one(Path(out), motion_id, parents, min_frames, max_frames, bone_tol)
        for problem in problems:
            kind = problem.split(":", 1)[0]
            per_kind[kind] += 1
            per_subdataset[subdataset][kind] += 1
            issues.append({"id": motion_id, "subdataset": subdataset, "problem": problem})
    return {
        "checked": len(ids),
        "passed": len(ids) - len({i["id"] for i in issues}),
        "range": [min_frames, max_frames],
        "bone_std_tolerance": bone_tol,
        "problems": dict(per_kind),
        "problems_per_subdataset": {k: dict(v) for k, v in sorted(per_subdataset.items())},
        "issues": issues,
    }


def _markdown(report: BuildReport) -> str:
    totals = report.totals()
    reasons = sorted({r for c in report.subdatasets.values() for r in c.rejected})
    lines = [
        f"# AMASS build report ({report.mode})",
        "",
        f"Read {totals['read']} clips: {totals['written']} written ({totals['resumed']} verified from an earlier run), "
        f"{sum(totals['rejected'].values())} rejected; {totals['motion_files']} motion files with mirrors. "
        f"Every clip accounted for: {'yes' if totals['accounted'] else 'NO'}.",
        "",
        "| sub-dataset | read | written | " + " | ".join(reasons) + (" | " if reasons else "") + "missing text |",
        "| --- | --- | --- | " + "--- | " * len(reasons) + "--- |",
    ]
    for name, counts in sorted(report.subdatasets.items()):
        cells = [str(counts.rejected.get(r, 0)) for r in reasons]
        lines.append(
            f"| {name} | {counts.read} | {counts.written} | "
            + " | ".join(cells)
            + (" | " if cells else "")
            + f"{counts.missing_text} |"
        )
    checks = report.checks
    if checks:
        lines += [
            "",
            f"Checks: {checks['passed']} of {checks['checked']} motions pass "
            f"(frames {checks['range'][0]}..{checks['range'][1]}, bone-length std <= {checks['bone_std_tolerance']}).",
        ]
        for kind, count in sorted(checks["problems"].items()):
            lines.append(f"- {kind}: {count}")
    if report.missing_split_ids:
        lines += ["", "Split ids not built: " + ", ".join(f"{k} {v}" for k, v in report.missing_split_ids.items())]
    if report.unmatched_captions:
        lines += ["", f"Captioned sequences absent from the AMASS folder: {report.unmatched_captions}."]
    if report.stats_over:
        lines += ["", f"Mean/Std computed over: {report.stats_over}."]
    return "\n".join(lines) + "\n"


def write_report(report: BuildReport, out: str | Path) -> None:
    out = Path(out)
    (out / f"{REPORT_NAME}.json").write_text(json.dumps(report.to_dict(), indent=1), encoding="utf-8")
    (out / f"{REPORT_NAME}.md").write_text(_markdown(report), encoding="utf-8")
