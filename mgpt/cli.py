"""The user-facing `mgpt` command: generate, caption, predict, inbetween, ask, render, export, info, verify.

Only argparse and the skeleton table are imported here; each verb imports what it needs when it
runs (mgpt/cli_commands.py), so `mgpt --help` starts without torch. Bad input ends with one line on
stderr and exit status 2, never a traceback; an unexpected failure prints one line and exits with 1
(set MGPT_DEBUG=1 to see its traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from mgpt.cli_commands import run
from mgpt.motion.skeleton import get_skeleton, skeleton_names

DEFAULT_MODEL = os.path.join("runs", "quickstart", "bundle")
EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2
OUTPUTS = (
    "the suffix picks the format: .gif / .mp4 (animation; .mp4 needs ffmpeg), .png (film strip), .bvh, "
    ".joints.npy (joint positions), .npy (features)"
)
SKELETONS = [get_skeleton(name) for name in skeleton_names()]
MOTION_FILE = (
    "a .npy motion: "
    + ", ".join(f"features (T, {s.feature_dim}) / joints (T, {len(s.joint_names)}, 3) for {s.name}" for s in SKELETONS)
    + "; the layout is read off the shape"
)
DURATION = (
    "seconds, more than 0 and at most the bundle's longest motion: max_frames / fps = "
    + ", ".join(f"{s.max_frames} / {s.fps:g} = {s.max_frames / s.fps:g} s for {s.name} models" for s in SKELETONS)
    + "; shortest: one motion code, frames_per_code / fps (mgpt info shows both)"
)

VERBS = {
    "generate": (
        "make motions from a text description",
        """\
examples:
  mgpt generate "a person waves the right hand" --seconds 4 -o wave.gif
  mgpt generate "someone jumps twice" -n 3 -o jump.gif -o jump.bvh     # jump_0.gif ... jump_2.bvh
  mgpt generate "a person dances" --max-seconds 5 -o dance.gif          # also --min-seconds, or both
  mgpt generate "a man walks in a circle" --sample --temperature 0.8 --seed 7 -o walk.mp4""",
    ),
    "caption": (
        "describe a motion in words",
        """\
examples:
  mgpt caption motion.npy
  mgpt caption motion.joints.npy --skeleton humanml3d""",
    ),
    "predict": (
        "continue a motion",
        """\
examples:
  mgpt predict motion.npy --seconds 3 -o continued.gif     # given frames drawn in grey""",
    ),
    "inbetween": (
        "keep both ends of a motion and generate the part between them",
        """\
examples:
  mgpt inbetween motion.npy --keep 0.25 -o filled.gif      # first and last 25% kept (the default)""",
    ),
    "ask": (
        "any instruction; <motion> in it stands for the motion given with --motion",
        """\
examples:
  mgpt ask "Describe what the person does in <motion>" --motion m.npy
  mgpt ask "Show me a person doing a cartwheel" --answer motion -o cartwheel.gif""",
    ),
    "render": (
        "draw motions as a GIF / MP4 animation or a PNG film strip (no model needed)",
        """\
examples:
  mgpt render motion.npy -o motion.mp4
  mgpt render a.npy b.npy -o both.gif --caption "first" --caption "second"   # side by side""",
    ),
    "export": (
        "a checkpoint folder -> model bundle, or a .npy motion -> .bvh / .joints.npy / .npy",
        """\
The first argument decides what is exported:
  a folder (a run folder, its checkpoints/ folder or one step-XXXXXXXX checkpoint of an LM stage)
      -> a portable model bundle folder that MotionGPT.from_pretrained and --model load
  a .npy file (features or joints) -> the motion in the format of the -o suffix

examples:
  mgpt export runs/instruct/2026-12-12_10-00-00 --vq runs/vqvae/2026-12-11_09-00-00 -o my_bundle
  mgpt export runs/instruct/RUN/checkpoints/step-00300000 --vq VQ_RUN --stats data/hml/shards -o my_bundle
  mgpt export motion.npy -o motion.bvh
  mgpt export motion.npy -o motion.joints.npy""",
    ),
    "info": (
        "show what a model bundle holds",
        """\
examples:
  mgpt info --model runs/quickstart/bundle""",
    ),
    "verify": (
        "check shard sets and checkpoints against their recorded sizes and SHA-256",
        """\
Each PATH is a shard folder (motion, token or pair shards: every shard and index against
manifest.json, sample counts included) or a checkpoint folder (every file against COMPLETE).
One line per problem; exit status 2 when anything is missing or damaged.

examples:
  mgpt verify data/humanml3d/shards data/humanml3d/tokens
  mgpt verify runs/vqvae/RUN/checkpoints/step-00150000""",
    ),
}


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


def _model_options() -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False)
    group = parent.add_argument_group("model")
    group.add_argument(
        "--model",
        metavar="BUNDLE_DIR",
        default=os.environ.get("MGPT_MODEL") or DEFAULT_MODEL,
        help=f"model bundle folder (default: $MGPT_MODEL, else {DEFAULT_MODEL})",
    )
    group.add_argument("--device", default="auto", help="auto (CUDA when available), cpu, cuda:0, ... (default: auto)")
    return parent


def _decoding_options() -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False)
    group = parent.add_argument_group(
        "decoding (defaults: the bundle's settings for the verb's task: motion answers sampled with top-k 50, "
        "captions greedy; `mgpt info` lists them)"
    )
    mode = group.add_mutually_exclusive_group()
    mode.add_argument("--greedy", dest="mode", action="store_const", const="greedy", help="most likely token each step")
    mode.add_argument("--sample", dest="mode", action="store_const", const="sample", help="sample tokens")
    mode.add_argument("--beams", type=int, metavar="N", help="beam search with N beams")
    group.add_argument("--temperature", type=float, help="sampling temperature (> 0)")
    group.add_argument("--top-k", type=int, help="sample among the k most likely tokens (0: all)")
    group.add_argument("--top-p", type=float, help="nucleus sampling mass in (0, 1]")
    group.add_argument("--seed", type=int, help="random seed of sampling")
    group.add_argument("--template", type=int, default=0, metavar="ID", help="prompt template number (default: 0)")
    return parent


def _skeleton_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--skeleton", choices=skeleton_names(), help="state the motion's layout instead of reading it off the shape"
    )


def _output_option(parser: argparse.ArgumentParser, required: bool, what: str = "the motion") -> None:
    parser.add_argument(
        "-o",
        "--output",
        action="append",
        required=required,
        metavar="FILE",
        help=f"where to write {what}; repeat for several formats; {OUTPUTS}",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mgpt",
        formatter_class=_formatter,
        description="Motion-language models: text to motion, motion to text, motion completion.",
        epilog="Run `mgpt VERB --help` for a verb's options and examples. Bad input exits with status 2.",
    )
    verbs = parser.add_subparsers(dest="verb", metavar="VERB")
    model, decoding = _model_options(), _decoding_options()

    def verb(name: str, parents: list[argparse.ArgumentParser]) -> argparse.ArgumentParser:
        summary, examples = VERBS[name]
        return verbs.add_parser(
            name,
            help=summary,
            description=summary[0].upper() + summary[1:] + ".",
            epilog=examples,
            formatter_class=_formatter,
            parents=parents,
        )

    p = verb("generate", [model, decoding])
    p.add_argument("text", help="what the motion shows, in plain words")
    p.add_argument("--seconds", type=float, help=f"length of the motion ({DURATION}); default: the model decides")
    p.add_argument("--min-seconds", type=float, help="the motion lasts at least this long (instead of --seconds)")
    p.add_argument("--max-seconds", type=float, help="the motion lasts at most this long (instead of --seconds)")
    p.add_argument(
        "-n", type=int, default=1, help="number of motions (files get _0, _1, ...); n > 1 samples unless --greedy"
    )
    _output_option(p, True)

    p = verb("caption", [model, decoding])
    p.add_argument("motion", help=MOTION_FILE)
    _skeleton_option(p)

    p = verb("predict", [model, decoding])
    p.add_argument("motion", help=MOTION_FILE)
    p.add_argument("--seconds", type=float, help=f"length of the continuation ({DURATION}); default: the model decides")
    _skeleton_option(p)
    _output_option(p, True, "the given motion followed by its continuation")

    p = verb("inbetween", [model, decoding])
    p.add_argument("motion", help=MOTION_FILE)
    p.add_argument(
        "--keep",
        type=float,
        help="fraction kept at each end, in (0, 0.5) (default: the bundle's, 0.25 as the paper evaluates)",
    )
    _skeleton_option(p)
    _output_option(p, True, "the completed motion")

    p = verb("ask", [model, decoding])
    p.add_argument("instruction", help="the instruction; write <motion> where the given motion belongs")
    p.add_argument("--motion", metavar="FILE", help=f"the motion <motion> stands for: {MOTION_FILE}")
    p.add_argument(
        "--answer",
        choices=("auto", "motion", "text"),
        default="auto",
        help="what to answer; auto: the model's own choice (default)",
    )
    _skeleton_option(p)
    _output_option(p, False, "a motion answer")

    p = verb("render", [])
    p.add_argument("motions", nargs="+", metavar="MOTION", help=f"{MOTION_FILE}; several are drawn side by side")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="a .gif, .mp4 (needs ffmpeg) or .png file")
    p.add_argument("--caption", action="append", help="title of each motion (repeat once per motion)")
    p.add_argument("--fps", type=float, help="frame rate of the motions (default: the skeleton's)")
    _skeleton_option(p)

    p = verb("export", [])
    p.add_argument("source", help="a checkpoint / run folder of an LM stage, or a .npy motion (see above)")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="PATH",
        help="the bundle folder, or a .bvh / .joints.npy / .npy file for a motion",
    )
    p.add_argument(
        "--vq",
        metavar="VQ_CKPT",
        help="checkpoint / run folder of the tokenizer (default: the LM run's tokenizer_ckpt)",
    )
    p.add_argument(
        "--stats",
        metavar="PATH",
        help="Mean.npy/Std.npy folder, .npz or .json of the feature statistics (default: the ones in "
        "the tokenizer checkpoint's tokenizer.json, else its motion shards)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing bundle folder")
    p.add_argument(
        "--skip-sha256",
        action="store_true",
        help="check only the checkpoint files' sizes, not their SHA-256 (very large checkpoints)",
    )
    p.add_argument("--fps", type=float, help="frame rate written into a .bvh (default: the skeleton's)")
    _skeleton_option(p)

    verb("info", [model])

    p = verb("verify", [])
    p.add_argument("paths", nargs="+", metavar="PATH", help="shard folder (with manifest.json) or checkpoint folder")
    return parser


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help (0) or a usage error (2, message already printed)
        return int(stop.code or 0)
    if args.verb is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return int(run(args) or EXIT_OK)
    except KeyboardInterrupt:
        print(f"mgpt {args.verb}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as err:  # every input error of mgpt is a ValueError subclass
        if os.environ.get("MGPT_DEBUG"):
            raise
        print(f"mgpt {args.verb}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as err:  # a bug, not bad input: still one line, the traceback on request
        if os.environ.get("MGPT_DEBUG"):
            raise
        print(
            f"mgpt {args.verb}: internal error: {type(err).__name__}: {_one_line(err)} "
            "(set MGPT_DEBUG=1 for the traceback)",
            file=sys.stderr,
        )
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
