"""What each `mgpt` verb does (the parser is in mgpt/cli.py).

Every verb checks what it can before loading a model (output names, ffmpeg, motion files,
durations against the bundle's bundle.json), so bad input fails in a fraction of a second. For the
same reason what imports torch or transformers is imported inside the verb that needs it: `mgpt
--help` and the input checks run without them (tests/test_cli.py checks).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from mgpt.bundle.errors import BundleError, MotionInputError, RequestError
from mgpt.bundle.motion_io import MotionInput, check_output, load_motion, numbered, write_motion
from mgpt.checkpoint.folders import COMPLETE_MARKER, CheckpointError


def run(args: argparse.Namespace) -> int:
    verbs = {
        "generate": generate,
        "caption": caption,
        "predict": predict,
        "inbetween": inbetween,
        "ask": ask,
        "render": render,
        "export": export,
        "info": info,
        "verify": verify,
    }
    return verbs[args.verb](args)


# ---- shared steps -----------------------------------------------------------------------------


def _quiet() -> None:
    """No progress bars or notices from transformers in a command's output (DCP's single-process
    warning is silenced where checkpoints are read, mgpt.checkpoint.dcp)."""
    from transformers.utils import logging

    logging.set_verbosity_error()
    logging.disable_progress_bar()


def _bundle(args: argparse.Namespace):
    from mgpt.bundle.spec import BUNDLE_FILE, BundleSpec

    folder = Path(args.model)
    if not (folder / BUNDLE_FILE).is_file():
        where = "does not exist" if not folder.exists() else f"has no {BUNDLE_FILE}"
        raise BundleError(
            f"model bundle {folder} {where}: pass --model BUNDLE_DIR or set MGPT_MODEL "
            "(make a bundle with `mgpt export CHECKPOINT_DIR -o BUNDLE_DIR`)"
        )
    return folder, BundleSpec.load(folder)


def _load_model(folder: Path, args: argparse.Namespace):
    _quiet()
    from mgpt.bundle.pipeline import MotionGPT

    return MotionGPT.from_pretrained(folder, device=args.device)


def _decoding(args: argparse.Namespace) -> dict[str, Any]:
    options: dict[str, Any] = {"template_id": args.template}
    if args.beams is not None:
        options.update(mode="beam", num_beams=args.beams)
    elif args.mode is not None:
        options["mode"] = args.mode
    for name in ("temperature", "top_k", "top_p", "seed"):
        if getattr(args, name) is not None:
            options[name] = getattr(args, name)
    return options


def _outputs(paths: list[str] | None) -> list[Path]:
    for path in paths or []:
        check_output(path)
    return [Path(p) for p in paths or []]


def _motion(path: str, args: argparse.Namespace, spec=None) -> MotionInput:
    motion = load_motion(path, args.skeleton)
    if spec is not None and motion.skeleton != spec.skeleton:
        raise MotionInputError(
            f"{path} is a {motion.skeleton} motion ({motion.kind} {motion.array.shape}); "
            f"this model reads {spec.skeleton} motions"
        )
    return motion


def _text(value: str, what: str) -> str:
    if not value.strip():
        raise RequestError(f"the {what} is empty")
    return value


def _notes(result) -> None:
    for issue in result.issues:
        print(f"note: {issue}", file=sys.stderr)


def _save(result, outputs: list[Path], what: str = "") -> None:
    for path in outputs:
        result.save(path)
        print(f"wrote {path} ({result.num_frames} frames, {result.seconds:.2f} s{what})")


def _given_note(result) -> str:
    given = int(result.given.sum()) if result.given is not None else 0
    return f"; {given} given, {result.num_frames - given} generated"


# ---- verbs --------------------------------------------------------------------------------------


def generate(args: argparse.Namespace) -> int:
    _text(args.text, "prompt")
    outputs = _outputs(args.output)
    folder, spec = _bundle(args)
    lengths = {"seconds": args.seconds, "min_seconds": args.min_seconds, "max_seconds": args.max_seconds}
    for name, value in lengths.items():
        if value is not None:
            spec.frames_for(value, f"--{name.replace('_', '-')}")
    if args.seconds is not None and (args.min_seconds is not None or args.max_seconds is not None):
        raise RequestError("give --seconds or --min-seconds / --max-seconds, not both")
    if args.n < 1:
        raise RequestError(f"-n must be at least 1, got {args.n}")
    model = _load_model(folder, args)
    results = model.generate(args.text, n=args.n, **lengths, **_decoding(args))
    for i, result in enumerate(results):
        _save(result, [numbered(p, i) for p in outputs] if args.n > 1 else outputs)
        _notes(result)
    return 0


def caption(args: argparse.Namespace) -> int:
    folder, spec = _bundle(args)
    motion = _motion(args.motion, args, spec)
    result = _load_model(folder, args).caption(motion, **_decoding(args))
    print(result.text)
    _notes(result)
    return 0


def predict(args: argparse.Namespace) -> int:
    outputs = _outputs(args.output)
    folder, spec = _bundle(args)
    motion = _motion(args.motion, args, spec)
    if args.seconds is not None:
        spec.frames_for(args.seconds)
    result = _load_model(folder, args).predict(motion, seconds=args.seconds, **_decoding(args))
    _save(result, outputs, _given_note(result))
    _notes(result)
    return 0


def inbetween(args: argparse.Namespace) -> int:
    if args.keep is not None and not 0 < args.keep < 0.5:
        raise RequestError(f"--keep must be a fraction in (0, 0.5) kept at each end, got {args.keep:g}")
    outputs = _outputs(args.output)
    folder, spec = _bundle(args)
    motion = _motion(args.motion, args, spec)
    result = _load_model(folder, args).inbetween(motion, keep=args.keep, **_decoding(args))
    _save(result, outputs, _given_note(result))
    _notes(result)
    return 0


def ask(args: argparse.Namespace) -> int:
    _text(args.instruction, "instruction")
    outputs = _outputs(args.output)
    folder, spec = _bundle(args)
    motion = _motion(args.motion, args, spec) if args.motion else None
    if motion is None and "<motion>" in args.instruction:
        raise RequestError("the instruction mentions <motion> but no motion was given: add --motion FILE")
    options = _decoding(args)
    options.pop("template_id")
    result = _load_model(folder, args).ask(args.instruction, motion=motion, answer=args.answer, **options)
    if result.has_motion:
        if outputs:
            _save(result, outputs)
        else:
            print(
                f"the answer is a motion of {result.num_frames} frames ({result.seconds:.2f} s); "
                "pass -o FILE to save it"
            )
    else:
        print(result.text)
        if outputs:
            print("note: the answer is text; no motion file written", file=sys.stderr)
    _notes(result)
    return 0


def render(args: argparse.Namespace) -> int:
    from mgpt.motion import features_to_joints

    kind = check_output(args.output)
    if kind not in ("gif", "mp4", "png"):
        raise RequestError(
            f"render writes .gif, .mp4 or .png files, not {Path(args.output).name!r} "
            "(use `mgpt export` for motion files)"
        )
    motions = [_motion(path, args) for path in args.motions]
    skeletons = sorted({m.skeleton for m in motions})
    if len(skeletons) > 1:
        raise MotionInputError(f"the motions mix skeletons {skeletons}; render one skeleton at a time")
    if args.caption is not None and len(args.caption) != len(motions):
        raise RequestError(f"give one --caption per motion ({len(motions)}), got {len(args.caption)}")
    skeleton = skeletons[0]
    joints = [m.array if m.kind == "joints" else features_to_joints(m.array, skeleton=skeleton) for m in motions]
    captions = args.caption or [Path(m.source).name for m in motions]
    if kind == "png":
        from mgpt.render import render_filmstrip

        render_filmstrip(joints, args.output, captions=captions, skeleton=skeleton)
        print(f"wrote {args.output}")
    else:
        from mgpt.render import render_video

        frames = render_video(joints, args.output, captions=captions, fps=args.fps, skeleton=skeleton)
        print(f"wrote {args.output} ({frames} frames)")
    return 0


def export(args: argparse.Namespace) -> int:
    source = Path(args.source)
    if source.is_dir():
        if args.fps is not None or args.skeleton is not None:
            raise RequestError("--fps and --skeleton apply to motion files, not to checkpoint export")
        _quiet()
        from mgpt.bundle.consolidate import export_checkpoints

        out = export_checkpoints(
            source,
            args.output,
            vq_checkpoint=args.vq,
            stats=args.stats,
            overwrite=args.force,
            verify_sha256=not args.skip_sha256,
        )
        print(f"wrote model bundle {out}")
        return 0
    if not source.exists():
        raise RequestError(f"{source} does not exist (give a checkpoint folder or a .npy motion)")
    if source.suffix.lower() != ".npy":
        raise RequestError(f"{source} is neither a checkpoint folder nor a .npy motion file")
    if args.vq or args.stats or args.force or args.skip_sha256:
        raise RequestError("--vq, --stats, --force and --skip-sha256 apply to checkpoint export, not to motion files")
    kind = check_output(args.output)
    if kind not in ("bvh", "joints", "features"):
        raise RequestError(
            f"a motion exports to .bvh, .joints.npy or .npy, not {Path(args.output).name!r} "
            "(use `mgpt render` for pictures)"
        )

    motion = _motion(str(source), args)
    arrays = {"features" if motion.kind == "features" else "joints": motion.array}
    path = write_motion(args.output, motion.skeleton, args.fps, **arrays)
    print(f"wrote {path} ({motion.skeleton} {motion.kind} in, {kind} out)")
    return 0


def info(args: argparse.Namespace) -> int:
    from mgpt.bundle.spec import MANIFEST_FILE, read_json

    folder, spec = _bundle(args)
    lines = [
        f"bundle      {folder}",
        f"skeleton    {spec.skeleton} ({spec.feature_dim}-d features, {spec.fps:g} fps)",
        f"tokenizer   {spec.vq.preset}, {spec.vq.quantizer} quantizer: {spec.codebook_size} codes, "
        f"{spec.frames_per_code} frames per code",
        f"language    T5 {spec.lm.preset} ({spec.stage or 'stage unknown'})",
        f"decoding    {_decoding_summary(spec)}",
        f"durations   {spec.min_seconds:g} .. {spec.max_seconds:g} s",
        f"tasks       {', '.join(spec.tasks) or 'unknown'}",
    ]
    if (folder / MANIFEST_FILE).is_file():
        manifest = read_json(folder / MANIFEST_FILE)
        lines.append(f"made by     {manifest.get('producer')} on {manifest.get('created_utc')}")
        lines += [f"source      {s.get('role')}: {s.get('path')}" for s in manifest.get("sources", [])]
    print("\n".join(lines))
    return 0


def verify(args: argparse.Namespace) -> int:
    """Every PATH against its manifest or COMPLETE marker; one line per problem, 2 when any."""
    from mgpt.data.integrity import MANIFEST, verify_shard_set

    failed = False
    for path in map(Path, args.paths):
        if (path / COMPLETE_MARKER).is_file():
            from mgpt.checkpoint.digests import verify_checkpoint  # imports torch: only for checkpoints

            try:
                verify_checkpoint(path)
                print(f"{path}: checkpoint ok")
            except CheckpointError as err:
                print(f"{path}: {err}", file=sys.stderr)
                failed = True
        elif (path / MANIFEST).is_file():
            report = verify_shard_set(path)
            for problem in report["problems"]:
                print(f"{path}: {problem}", file=sys.stderr)
            failed |= bool(report["problems"])
            state = f"{len(report['problems'])} problem(s)" if report["problems"] else "ok"
            print(
                f"{path}: {report['kind']}, {report['shards']} shards, {report['samples']} samples, "
                f"{report['bytes'] / 1e6:.1f} MB hashed in {report['seconds']:.2f} s: {state}"
            )
        else:
            raise RequestError(f"{path} is neither a shard folder (manifest.json) nor a checkpoint ({COMPLETE_MARKER})")
    return 2 if failed else 0


def _decoding_summary(spec) -> str:
    """The bundle's per-task decoding, grouped: 'sample (top-k 50, temperature 1): t2m, ...; greedy: m2t, ...'."""
    from mgpt.lm.templates import answer_kind

    groups: dict[str, list[str]] = {}
    for task in spec.tasks:
        d = spec.lm.decoding.for_task(task, answer_kind(task))
        detail = {
            "sample": f" (top-k {d.top_k}, top-p {d.top_p:g}, temperature {d.temperature:g})",
            "beam": f" ({d.num_beams} beams)",
        }.get(str(d.mode), "")
        groups.setdefault(f"{d.mode}{detail}", []).append(task)
    return "; ".join(f"{how}: {', '.join(tasks)}" for how, tasks in groups.items()) or "unknown"
