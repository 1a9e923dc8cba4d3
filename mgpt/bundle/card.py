"""The bundle's model card: `README.md` with the Hugging Face Hub's YAML header (library_name,
tags, datasets and, once `mgpt-eval` has scored the bundle, its results as `model-index`), then a
short description and the evaluation table.

The card is documentation, not weights: manifest.json does not hash it, so `mgpt-eval` can add
its results to an exported bundle without invalidating it. The header is built with
huggingface_hub's `ModelCardData`/`EvalResult`, the Hub's own schema.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from huggingface_hub import EvalResult, ModelCard, ModelCardData

from mgpt.bundle.spec import BundleSpec

CARD_FILE = "README.md"
LIBRARY_NAME = "mgpt"
# Skeleton of the bundle -> the dataset family its motions come from.
DATASETS = {"humanml3d": ["HumanML3D"], "kit": ["KIT-ML"]}
TASK_TYPES = {
    "t2m": "text-to-motion",
    "m2t": "motion-to-text",
    "prediction": "motion-prediction",
    "inbetween": "motion-in-between",
    "reconstruction": "motion-reconstruction",
}


def _eval_results(report: dict[str, Any], row: str, dataset: str) -> list[EvalResult]:
    protocol = report.get("protocol", {})
    split = protocol.get("split", "test")
    results = []
    for task, rows in report.get("results", {}).items():
        for metric, value in (rows.get(row) or {}).items():
            if not isinstance(value, dict) or "mean" not in value:
                continue
            results.append(
                EvalResult(
                    task_type=TASK_TYPES.get(task, task),
                    dataset_type=dataset.lower(),
                    dataset_name=dataset,
                    dataset_split=split,
                    metric_type=metric,
                    metric_name=metric,
                    metric_value=round(float(value["mean"]), 6),
                    metric_config=str(protocol.get("protocol", "paper")),
                )
            )
    return results


def model_card(
    spec: BundleSpec, name: str, report: dict[str, Any] | None = None, row: str | None = None, evaluation: str = ""
) -> ModelCard:
    """The card of a bundle; `report` (an `mgpt-eval` metrics.json) adds the results of its `row` to
    the header, `evaluation` (its markdown table, from mgpt.eval.tables) to the body."""
    datasets = DATASETS.get(spec.skeleton, [spec.skeleton])
    tags = ["motion-generation", "text-to-motion", "motion-captioning", "motiongpt", "t5", spec.skeleton]
    data = ModelCardData(
        library_name=LIBRARY_NAME,
        tags=tags,
        datasets=datasets,
        model_name=name,
        eval_results=_eval_results(report, row or name, datasets[0]) if report else None,
    )
    tasks = ", ".join(spec.tasks) or "the tasks of its training stage"
    body = [
        f"# {name}",
        "",
        f"A MotionGPT-style motion-language model made with [mgpt](https://pypi.org/project/mgpt/): a VQ-VAE motion "
        f"tokenizer ({spec.codebook_size} codes, {spec.frames_per_code} frames per code) and a T5 language model "
        f"({spec.lm.preset}) over text and motion tokens, for {spec.skeleton} motions at {spec.fps:g} fps "
        f"(at most {spec.max_frames} frames). Stage: {spec.stage or 'unknown'}; tasks: {tasks}.",
        "",
        "```python",
        "from mgpt import MotionGPT",
        'model = MotionGPT.from_pretrained("REPO_ID_OR_FOLDER")',
        'model.generate("a person waves the right hand", seconds=4)[0].save("wave.gif")',
        "```",
    ]
    if evaluation:
        body += ["", "## Evaluation", "", evaluation]
    return ModelCard(f"---\n{data.to_yaml()}\n---\n\n" + "\n".join(body) + "\n")


def write_model_card(
    folder: Path,
    spec: BundleSpec,
    name: str | None = None,
    report: dict[str, Any] | None = None,
    row: str | None = None,
    evaluation: str = "",
) -> Path:
    """Write `<folder>/README.md`; `name` defaults to the folder's name."""
    folder = Path(folder)
    path = folder / CARD_FILE
    model_card(spec, name or folder.resolve().name, report, row, evaluation).save(path)
    return path
