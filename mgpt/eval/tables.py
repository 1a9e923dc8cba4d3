"""Markdown tables of a protocol report, shaped like the paper's.

`table2` has the columns of MotionGPT's Table 2 (four tasks side by side: text-to-motion R TOP1,
FID, Div; motion-to-text R TOP3, Bleu@4, Cider; prediction FID, Div, ADE, FDE; in-between FID,
Div, ADE), Real row first. The per-task tables give every metric of a task; `table8` is the
tokenizer reconstruction table. A cell is "mean±ci95"; "-" where a row has no value (a task
not run, or a metric the Real row leaves empty as the paper does). `caption` says under which
protocol and decoding a table's numbers were produced; every table of `render_report` and of
`mgpt-eval`'s printout carries one.
"""

from __future__ import annotations

from typing import Any

from mgpt.eval.protocol import REAL_ROW
from mgpt.eval.protocols import TASK_NAMES, describe_decoding, describe_protocol

Column = tuple[str, str, str]  # (task, metric, header)

TABLE2_COLUMNS: list[Column] = [
    ("t2m", "r_precision_top1", "T2M R TOP1↑"),
    ("t2m", "fid", "T2M FID↓"),
    ("t2m", "diversity", "T2M Div→"),
    ("m2t", "r_precision_top3", "M2T R TOP3↑"),
    ("m2t", "bleu4_{refs}", "M2T Bleu@4↑"),
    ("m2t", "cider_{refs}", "M2T Cider↑"),
    ("prediction", "fid", "Pred FID↓"),
    ("prediction", "diversity", "Pred Div→"),
    ("prediction", "ade", "Pred ADE↓"),
    ("prediction", "fde", "Pred FDE↓"),
    ("inbetween", "fid", "In-between FID↓"),
    ("inbetween", "diversity", "In-between Div→"),
    ("inbetween", "ade", "In-between ADE↓"),
]

TASK_COLUMNS: dict[str, list[tuple[str, str]]] = {
    "t2m": [
        ("r_precision_top1", "R TOP1↑"),
        ("r_precision_top2", "R TOP2↑"),
        ("r_precision_top3", "R TOP3↑"),
        ("fid", "FID↓"),
        ("mm_dist", "MM Dist↓"),
        ("diversity", "Diversity→"),
        ("multimodality", "MModality↑"),
    ],
    "m2t": [
        ("r_precision_top1", "R TOP1↑"),
        ("r_precision_top3", "R TOP3↑"),
        ("mm_dist", "MM Dist↓"),
        ("bleu1_{refs}", "Bleu@1↑"),
        ("bleu4_{refs}", "Bleu@4↑"),
        ("rouge_l_{refs}", "Rouge↑"),
        ("cider_{refs}", "Cider↑"),
        ("bertscore_{refs}", "BertScore↑"),
    ],
    "prediction": [
        ("fid", "FID↓"),
        ("diversity", "Div→"),
        ("ade", "ADE↓"),
        ("fde", "FDE↓"),
        ("ade_per_joint", "ADE per joint↓"),
        ("fde_per_joint", "FDE per joint↓"),
    ],
    "inbetween": [
        ("fid", "FID↓"),
        ("diversity", "Div→"),
        ("ade", "ADE↓"),
        ("fde", "FDE↓"),
        ("ade_per_joint", "ADE per joint↓"),
        ("fde_per_joint", "FDE per joint↓"),
    ],
    "reconstruction": [
        ("mpjpe", "MPJPE↓"),
        ("pa_mpjpe", "PA-MPJPE↓"),
        ("accl", "ACCL↓"),
        ("fid", "FID↓"),
        ("diversity", "Div→"),
        ("perplexity", "Perplexity↑"),
        ("used_codes", "Used codes↑"),
    ],
}

TASK_TITLES = {
    "t2m": "Text-to-motion",
    "m2t": "Motion-to-text",
    "prediction": "Motion prediction",
    "inbetween": "Motion in-between",
    "reconstruction": "Table 8: tokenizer reconstruction",
}
REFERENCE_STYLES = {"raw": "raw captions", "tokens": "lemmatised tokens"}


def cell(summary: dict[str, Any] | None, digits: int = 3) -> str:
    if summary is None:
        return "-"
    # Round-off of an exact zero (FID of a set with itself) must not print as "-0.000".
    mean = 0.0 if abs(summary["mean"]) < 0.5 * 10.0**-digits else summary["mean"]
    return f"{mean:.{digits}f}±{summary['ci95']:.{digits}f}"


def _markdown(headers: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(" --- " for _ in headers) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def row_names(report: dict[str, Any], tasks: list[str]) -> list[str]:
    """Real first, then every other row in the order the report lists them."""
    names: list[str] = []
    for task in tasks:
        names.extend(n for n in report["results"].get(task, {}) if n not in names)
    return sorted(names, key=lambda n: n != REAL_ROW)


def _value(report: dict[str, Any], task: str, row: str, metric: str) -> dict[str, Any] | None:
    return report["results"].get(task, {}).get(row, {}).get(metric)


def table2(report: dict[str, Any], refs: str = "raw") -> str:
    """The four generation tasks side by side (captioning scored against `refs` references)."""
    tasks = [t for t in ("t2m", "m2t", "prediction", "inbetween") if t in report["results"]]
    rows = [
        [name] + [cell(_value(report, task, name, metric.format(refs=refs))) for task, metric, _ in TABLE2_COLUMNS]
        for name in row_names(report, tasks)
    ]
    return _markdown(["Methods"] + [header for _, _, header in TABLE2_COLUMNS], rows)


def task_table(report: dict[str, Any], task: str, refs: str = "raw") -> str:
    columns = TASK_COLUMNS[task]
    rows = [
        [name] + [cell(_value(report, task, name, metric.format(refs=refs))) for metric, _ in columns]
        for name in row_names(report, [task])
    ]
    return _markdown(["Methods"] + [header for _, header in columns], rows)


def table8(report: dict[str, Any]) -> str:
    return task_table(report, "reconstruction")


def caption(report: dict[str, Any], tasks: list[str]) -> str:
    """The protocol and, per model, the decoding of `tasks` that produced a table."""
    p = report["protocol"]
    # Reports written before named protocols existed were all of the length protocol.
    parts = [describe_protocol(p.get("protocol", "length"), p.get("length", "gt"))]
    decoding_tasks = [t for t in tasks if t != "reconstruction"]
    if "t2m" in decoding_tasks:
        decoding_tasks.append("multimodality")
    for name, per_task in p.get("decoding", {}).items():
        shown = [f"{TASK_NAMES[t]} {describe_decoding(per_task[t])}" for t in decoding_tasks if t in per_task]
        if shown:
            parts.append(f"{name} decoding: " + "; ".join(shown))
    if tasks == ["reconstruction"]:
        parts.append("Tokenizer encode/decode, no language-model decoding")
        if not p.get("with_evaluator", True):
            parts.append("FID and Diversity need an evaluator ('-': none was given)")
    return "*" + ". ".join(parts) + ".*"


def generation_tasks(report: dict[str, Any]) -> list[str]:
    return [t for t in ("t2m", "m2t", "prediction", "inbetween") if t in report.get("results", {})]


def generation_summary(report: dict[str, Any]) -> str:
    """Table 2 with its caption ("" for a report without generation tasks): the console and the model card."""
    generation = generation_tasks(report)
    return table2(report) + "\n\n" + caption(report, generation) if generation else ""


def render_report(report: dict[str, Any]) -> str:
    """The whole markdown document: Table 2, then one table per task run (and Table 8), each captioned."""
    p = report["protocol"]
    parts = [
        f"# Evaluation ({p.get('split', 'test')} split, {p['num_samples']} motions, {p['replications']} "
        f"replications, seed {p['seed']}, protocol {p.get('protocol', 'length')})",
        "",
    ]
    results = report["results"]
    generation = generation_tasks(report)
    if generation:
        parts += [
            "## Table 2: four motion-related tasks (captioning against raw captions)",
            "",
            table2(report),
            "",
            caption(report, generation),
            "",
        ]
    for task in generation:
        if task == "m2t":
            for refs, label in REFERENCE_STYLES.items():
                parts += [
                    f"## {TASK_TITLES[task]} (references: {label})",
                    "",
                    task_table(report, task, refs),
                    "",
                    caption(report, [task]),
                    "",
                ]
        else:
            parts += [f"## {TASK_TITLES[task]}", "", task_table(report, task), "", caption(report, [task]), ""]
    if "reconstruction" in results:
        parts += [
            f"## {TASK_TITLES['reconstruction']}",
            "",
            table8(report),
            "",
            caption(report, ["reconstruction"]),
            "",
        ]
    parts.append(
        "Cells: mean±95% interval (1.96·std/√n over replications). ADE/FDE: per frame, the L2 norm of the "
        "whole flattened pose difference (J×3 values; the paper's definition), in skeleton units (m for "
        'HumanML3D); "per joint": the mean joint distance instead (not comparable with the paper). '
        "MPJPE/PA-MPJPE/ACCL in mm, Bleu/Rouge/Cider/BertScore ×100."
    )
    return "\n".join(parts) + "\n"
