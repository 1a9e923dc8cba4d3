"""Write the quickstart report: the evaluation tables, GIFs of generated motions and captions of
test motions, from an exported bundle (no training stack needed).

    python launch/make_report.py --bundle runs/quickstart/bundle --data runs/quickstart/procedural \
        --tables runs/quickstart/eval/tables.md --out runs/quickstart/report
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

PROMPTS = [
    ("a person waves the right hand", 4.0),
    ("a person walks forward", 5.0),
    ("someone jumps in place", 3.0),
    ("a person kicks with the left leg", 3.0),
    ("a man squats down and stands back up", 4.0),
    ("a person claps hands", 3.0),
]


def _first_caption(text_file: Path) -> str:
    line = text_file.read_text(encoding="utf-8").splitlines()[0]
    return line.split("#", 1)[0]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True, help="HumanML3D-layout folder (test.txt, new_joint_vecs, texts)")
    p.add_argument("--tables", type=Path, help="markdown tables written by mgpt-eval")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--captions", type=int, default=6, help="test motions to caption")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    from mgpt import MotionGPT
    from mgpt.render import render_filmstrip, render_video

    model = MotionGPT.from_pretrained(args.bundle)
    media = args.out / "media"
    media.mkdir(parents=True, exist_ok=True)
    lines = ["# mgpt quickstart report", ""]
    if args.tables and args.tables.is_file():
        lines += ["## Evaluation", "", args.tables.read_text(encoding="utf-8").strip(), ""]

    lines += ["## Text to motion", ""]
    for i, (prompt, seconds) in enumerate(PROMPTS):
        out = model.generate(prompt, seconds=seconds, mode="sample", temperature=0.8, seed=args.seed + i)[0]
        name = f"t2m_{i}"
        if out.joints is None:
            lines += [f"- **{prompt}** ({seconds:g} s): no motion came back ({'; '.join(out.issues)})"]
            continue
        render_video([out.joints], media / f"{name}.gif", captions=[prompt])
        np.save(media / f"{name}.npy", out.features)
        lines += [
            f"**{prompt}** ({seconds:g} s asked, {out.num_frames / 20:.1f} s generated)",
            "",
            f"![{prompt}](media/{name}.gif)",
            "",
        ]

    lines += [
        "## Motion to text (test split)",
        "",
        "| motion | reference caption | generated caption |",
        "|---|---|---|",
    ]
    ids = (args.data / "test.txt").read_text().split()[: args.captions]
    strips = []
    for motion_id in ids:
        features = np.load(args.data / "new_joint_vecs" / f"{motion_id}.npy", allow_pickle=False)
        generated = model.caption(features).text
        reference = _first_caption(args.data / "texts" / f"{motion_id}.txt")
        strips.append(
            (motion_id, np.load(args.data / "new_joints" / f"{motion_id}.npy", allow_pickle=False), generated)
        )
        lines.append(f"| {motion_id} | {reference} | {generated} |")
    if strips:
        render_filmstrip([j for _, j, _ in strips], media / "captioned.png", captions=[c for _, _, c in strips])
        lines += ["", "![captioned test motions](media/captioned.png)", ""]

    report = args.out / "README.md"
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"report: {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
