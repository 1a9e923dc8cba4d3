"""Write the real-mocap report: evaluation tables, held-out clips next to their reconstructions,
motions generated for held-out captions, and captions of every held-out clip scored on whether
they name the action (the Bandai content label's verb: "walk", "wave", "bow", ...).

    python launch/real_mocap_report.py --bundle runs/real_mocap/bundle --shards runs/real_mocap/shards \
        --tables runs/real_mocap/eval/tables.md --out runs/real_mocap/report

Also writes <out>/quality.json: the action-word accuracy of the captions, the counts behind it
(over every held-out clip unless --captions limits them) and its 95 % interval from resampling
whole performances (content x style pairs), whose takes are captioned alike.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def held_out(shards: Path, split: str):
    """The split's captioned motions from the sources themselves (mirrored copies left out)."""
    from mgpt.data.loader import ShardSet
    from mgpt.data.motion_batch import ExampleSpec
    from mgpt.data.random_access import ShardIndexDataset
    from mgpt.data.schema import decode_motion_sample
    from mgpt.eval.protocol_data import MotionEntry

    index = ShardIndexDataset(ShardSet(shards), split, ExampleSpec(), normalize=False)
    samples = (decode_motion_sample(index.raw(i)) for i in range(len(index)))
    return [
        MotionEntry(s.meta.id, np.array(s.features), s.captions, s.meta.fps)
        for s in samples
        if s.captions and s.meta.mirror_of is None
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("--shards", type=Path, required=True, help="motion shard set with the held-out split")
    p.add_argument("--split", default="test")
    p.add_argument("--tables", type=Path, help="markdown tables written by mgpt-eval")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--gifs", type=int, default=4, help="held-out clips shown with their reconstruction")
    p.add_argument("--prompts", type=int, default=4, help="held-out captions to generate motions for")
    p.add_argument("--captions", type=int, default=0, help="held-out clips to caption (0: every one)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    from mgpt import MotionGPT
    from mgpt.data.sources.bandai_captions import ACTION_WORDS, labels_from_id, names_action
    from mgpt.eval.grouped_interval import share_interval_by_group
    from mgpt.eval.protocol_data import EvalSample
    from mgpt.eval.reconstruction import Reconstructor
    from mgpt.motion import features_to_joints
    from mgpt.render import render_video

    model = MotionGPT.from_pretrained(args.bundle)
    entries = [e for e in held_out(args.shards, args.split) if e.features.shape[0] >= 8]
    if not entries:
        print(
            f"real_mocap_report: error: split {args.split!r} of {args.shards} has no captioned motion", file=sys.stderr
        )
        return 2
    media = args.out / "media"
    media.mkdir(parents=True, exist_ok=True)
    lines = [
        "# mgpt on real mocap",
        "",
        f"Held-out split `{args.split}` of `{args.shards}`: {len(entries)} clips "
        "(mirrored copies not counted), no take of their content x style pair seen in training.",
        "",
    ]
    if args.tables and args.tables.is_file():
        lines += ["## Evaluation", "", args.tables.read_text(encoding="utf-8").strip(), ""]

    lines += ["## Held-out clips and their reconstruction by the tokenizer", ""]
    tokenizer = Reconstructor.from_bundle(model)
    shown = entries[: args.gifs]
    samples = [EvalSample(e.id, e.features[: model.spec.max_frames], e.captions[0].text, [], []) for e in shown]
    for i, (entry, (recon, _)) in enumerate(zip(shown, tokenizer(samples))):
        real = np.asarray(features_to_joints(entry.features[: recon.shape[0]]))
        render_video(
            [real, np.asarray(features_to_joints(recon))],
            media / f"recon_{i}.gif",
            captions=["held-out clip", "reconstruction"],
        )
        lines += [f"**{entry.id}**: {entry.captions[0].text}", "", f"![{entry.id}](media/recon_{i}.gif)", ""]

    lines += ["## Text to motion (captions of held-out clips)", ""]
    for i, entry in enumerate(entries[:: max(1, len(entries) // max(args.prompts, 1))][: args.prompts]):
        prompt = entry.captions[0].text
        seconds = round(entry.features.shape[0] / entry.fps, 1)
        out = model.generate(prompt, seconds=seconds, mode="sample", temperature=0.8, seed=args.seed + i)[0]
        if out.joints is None:
            lines += [f"- **{prompt}**: no motion came back ({'; '.join(out.issues)})", ""]
            continue
        render_video([out.joints], media / f"t2m_{i}.gif", captions=[prompt])
        lines += [
            f"**{prompt}** ({seconds:g} s asked, {out.num_frames / 20:.1f} s generated)",
            "",
            f"![{prompt}](media/t2m_{i}.gif)",
            "",
        ]

    lines += [
        "## Motion to text (every held-out clip)",
        "",
        "| clip | action | reference caption | generated caption | names the action |",
        "|---|---|---|---|---|",
    ]
    hits: list[bool] = []
    performances: list[tuple[str, str]] = []
    for entry in entries[: args.captions or None]:
        labels = labels_from_id(entry.id)
        generated = model.caption(entry.features[: model.spec.max_frames]).text
        action = ACTION_WORDS.get(labels[0]) if labels else None
        hit = "-" if action is None else ("yes" if names_action(generated, action) else "no")
        if action is not None:
            hits.append(hit == "yes")
            performances.append(labels)
        lines.append(f"| {entry.id} | {action or '-'} | {entry.captions[0].text} | {generated} | {hit} |")
    scored, named = len(hits), sum(hits)
    accuracy = named / scored if scored else None
    interval = share_interval_by_group(hits, performances, seed=args.seed) if scored else None
    groups = len(set(performances))
    summary = (
        "no clip has a Bandai content label"
        if accuracy is None
        else f"{named} of {scored} captions name the action: {accuracy:.1%}"
        + (
            ""
            if interval is None
            else f" (95% interval {interval[0]:.1%} to {interval[1]:.1%} over {groups} performances)"
        )
    )
    lines += ["", f"Action-word accuracy on the held-out clips: {summary}.", ""]
    quality = {
        "split": args.split,
        "clips": len(entries),
        "action_scored": scored,
        "action_named": named,
        "action_accuracy": accuracy,
        "action_performances": groups,
        "action_interval": None if interval is None else list(interval),
    }
    (args.out / "quality.json").write_text(json.dumps(quality, indent=1) + "\n")
    report = args.out / "README.md"
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"report: {report} (action-word accuracy: {summary})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
