"""Summarise a Hydra multirun of the tokenizer: one row per run folder, as markdown and CSV.

    mgpt-train --multirun stage=vqvae model.vq.codebook_size=256,512,1024
    mgpt-train --multirun stage=vqvae model/codes=ema-512,fsq-512,rvq-512   (quantizer kinds)
    mgpt-sweep-report runs/sweeps/vqvae/2026-12-12_10-00-00
    (or: python -m data_pipelines.sweep_report MULTIRUN_DIR)

A run folder is any folder under MULTIRUN_DIR holding the `config.yaml` and `run.json` that
`mgpt-train` writes at the start of a run;
its `metrics.json` (written at the end of training) gives the numbers. A run without
`metrics.json` (still running, crashed) is listed with its status, never left out. Writes
`sweep_report.md` and `sweep_report.csv` into MULTIRUN_DIR (or --out). When a run folder holds the
`code_usage.json` of data_pipelines/sweep_code_usage.py, its codes used over a whole split (the
training split by default) are a column too, and when it holds `eval/metrics.json` (`mgpt-eval
--tasks reconstruction --tokenizer <run> --out <run>/eval`), the FID of its reconstructions.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

REPORT_MD, REPORT_CSV = "sweep_report.md", "sweep_report.csv"
# (column, metric key in metrics.json, digits in the markdown table)
METRIC_COLUMNS = (
    ("mpjpe_mm", "val/mpjpe", 1),
    ("pa_mpjpe_mm", "val/pa_mpjpe", 1),
    ("accl_mm", "val/accl", 2),
    ("perplexity", "val/perplexity", 1),
    ("used_codes", "val/used_codes", 0),
)
COLUMNS = (
    "run",
    "swept",
    "K",
    "quantizer",
    *(c for c, _, _ in METRIC_COLUMNS),
    "fid",
    "split_used_codes",
    "steps",
    "wall_time_s",
    "status",
)
USAGE_FILE = "code_usage.json"
EVAL_FILE = Path("eval") / "metrics.json"


class SweepReportError(ValueError):
    """The folder holds no run of a sweep, or a run folder cannot be read."""


@dataclass
class RunRow:
    run: str
    codebook_size: int | None
    quantizer: str
    metrics: dict[str, float | None]
    steps: int | None
    wall_time_s: float | None
    status: str
    overrides: list[str]
    swept: str = ""
    split_used_codes: int | None = None  # from code_usage.json
    usage_split: str | None = None
    fid: float | None = None  # from eval/metrics.json

    def values(self) -> dict[str, Any]:
        return {
            "run": self.run,
            "swept": self.swept,
            "K": self.codebook_size,
            "quantizer": self.quantizer,
            **self.metrics,
            "fid": self.fid,
            "split_used_codes": self.split_used_codes,
            "steps": self.steps,
            "wall_time_s": self.wall_time_s,
            "status": self.status,
        }


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SweepReportError(f"cannot read {path}: {exc}") from None
    if not isinstance(data, dict):
        raise SweepReportError(f"{path} is not a mapping")
    return data


def read_run(folder: Path, root: Path) -> RunRow:
    config = _read_yaml(folder / "config.yaml")
    vq = (config.get("model") or {}).get("vq") or {}
    size = vq.get("codebook_size")
    # Runs from before the quantizer kinds had the EMA codebook only.
    quantizer = str(vq.get("quantizer", "ema"))
    name = str(folder.relative_to(root)) if folder != root else folder.name
    overrides_path = folder / ".hydra" / "overrides.yaml"
    overrides = yaml.safe_load(overrides_path.read_text()) if overrides_path.is_file() else []
    overrides = [str(o) for o in overrides or []]
    metrics_path = folder / "metrics.json"
    if not metrics_path.is_file():
        return RunRow(
            name,
            size,
            quantizer,
            dict.fromkeys((c for c, _, _ in METRIC_COLUMNS)),
            None,
            None,
            "no metrics.json",
            overrides,
        )
    try:
        summary = json.loads(metrics_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SweepReportError(f"cannot read {metrics_path}: {exc}") from None
    values = summary.get("metrics", {})
    metrics = {column: (float(values[key]) if key in values else None) for column, key, _ in METRIC_COLUMNS}
    missing = [key for column, key, _ in METRIC_COLUMNS if metrics[column] is None]
    status = "ok" if not missing else f"missing {', '.join(missing)}"
    return RunRow(name, size, quantizer, metrics, summary.get("steps"), summary.get("wall_time_s"), status, overrides)


def read_usage(row: RunRow, folder: Path) -> None:
    path = folder / USAGE_FILE
    if not path.is_file():
        return
    try:
        usage = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SweepReportError(f"cannot read {path}: {exc}") from None
    row.split_used_codes, row.usage_split = int(usage["used_codes"]), str(usage["split"])


def read_eval(row: RunRow, folder: Path) -> None:
    path = folder / EVAL_FILE
    if not path.is_file():
        return
    try:
        results = json.loads(path.read_text())["results"]["reconstruction"]
    except (OSError, json.JSONDecodeError, KeyError) as exc:
        raise SweepReportError(f"cannot read the reconstruction results of {path}: {exc}") from None
    model = next((v for name, v in results.items() if name != "Real"), None)
    if model is None or not model.get("fid"):
        raise SweepReportError(f"{path} holds no tokenizer row with an FID")
    row.fid = float(model["fid"]["mean"])


def find_run_folders(root: Path) -> list[Path]:
    if not root.is_dir():
        raise SweepReportError(f"{root} is not a folder")
    # run.json marks a run folder (checkpoint folders hold a config.yaml too, but no run.json).
    folders = sorted({p.parent for p in root.rglob("run.json") if (p.parent / "config.yaml").is_file()})
    if not folders:
        raise SweepReportError(f"no run folders (config.yaml + run.json) under {root}; is it a multirun folder?")
    return folders


def find_runs(root: Path) -> list[RunRow]:
    rows = []
    for folder in find_run_folders(root):
        rows.append(read_run(folder, root))
        read_usage(rows[-1], folder)
        read_eval(rows[-1], folder)
    mark_swept(rows)
    return sorted(rows, key=lambda r: (r.codebook_size is None, r.codebook_size or 0, r.quantizer, r.run))


def mark_swept(rows: list[RunRow]) -> None:
    """Set each row's `swept` to its overrides whose value is not the same in every run."""
    values: dict[str, set[str]] = {}
    for row in rows:
        for item in row.overrides:
            key, _, value = item.partition("=")
            values.setdefault(key, set()).add(value)
    varying = {key for key, seen in values.items() if len(seen) > 1 or len(rows) == 1}
    for row in rows:
        row.swept = " ".join(o for o in row.overrides if o.partition("=")[0] in varying and len(rows) > 1)


def _cell(value: Any, digits: int | None = None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if digits is not None and isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def render_markdown(rows: list[RunRow], root: Path) -> str:
    digits = {**{column: d for column, _, d in METRIC_COLUMNS}, "fid": 3}
    splits = sorted({r.usage_split for r in rows if r.usage_split})
    whole = f"used codes ({'/'.join(splits)} split)" if splits else "used codes (whole split)"
    head = [
        "run",
        "swept",
        "K",
        "quantizer",
        "MPJPE (mm)",
        "PA-MPJPE (mm)",
        "ACCL (mm)",
        "perplexity",
        "used codes",
        "FID",
        whole,
        "steps",
        "wall time (s)",
        "status",
    ]
    lines = [
        f"# Tokenizer sweep: {root}",
        "",
        f"{len(rows)} runs; validation on whole motions (lower is better for the errors).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in rows:
        values = row.values()
        cells = [_cell(values[c], digits.get(c)) for c in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    finished = [r for r in rows if r.metrics["mpjpe_mm"] is not None]
    if finished:
        best = min(finished, key=lambda r: r.metrics["mpjpe_mm"])
        lines += [
            "",
            f"Lowest MPJPE: K = {best.codebook_size}, {best.quantizer} ({best.metrics['mpjpe_mm']:.1f} mm, "
            f"run `{best.run}`).",
        ]
    return "\n".join(lines) + "\n"


def write_report(root: Path, out: Path | None = None) -> tuple[Path, Path]:
    rows = find_runs(root)
    out = out or root
    out.mkdir(parents=True, exist_ok=True)
    md_path, csv_path = out / REPORT_MD, out / REPORT_CSV
    md_path.write_text(render_markdown(rows, root))
    with open(csv_path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if v is None else v) for k, v in row.values().items()})
    return md_path, csv_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("multirun_dir", type=Path, help="the folder of a Hydra multirun (hydra.sweep.dir)")
    parser.add_argument("--out", type=Path, default=None, help="where to write the report (default: multirun_dir)")
    args = parser.parse_args(argv)
    try:
        md_path, csv_path = write_report(args.multirun_dir, args.out)
    except SweepReportError as exc:
        print(f"sweep_report: error: {exc}", file=sys.stderr)
        return 2
    print(f"sweep_report: wrote {md_path} and {csv_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
