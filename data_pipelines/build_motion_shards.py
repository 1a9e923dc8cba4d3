"""Build motion shards from any raw source: one command, every reader, one or several sources.

    python -m data_pipelines.build_motion_shards --kind humanml3d --source /data/HumanML3D \\
        --out data/humanml3d/shards --option 'split=["train","val","test"]' --mirror

    python -m data_pipelines.build_motion_shards --out shards --split-ratios 0.8,0.1,0.1 \\
        --source bvh:bandai_dataset1 --option cfg_dir=bandai_dataset1/cfg \\
        --source bvh:bandai_dataset2 --option cfg_dir=bandai_dataset2/cfg

`--source` is repeatable, as KIND:PATH (or PATH with --kind); each `--option` after a `--source`
belongs to that source (`name=...` names it; options before the first `--source` go to every
source). Uncut sources (bvh, joints, kitml_json) are cut into windows of --window-seconds
(mgpt/data/sources/windows.py has the rule); HumanML3D/KIT folders keep their benchmark cuts.
Sources without split files are split by --split-ratios / --split-file (mgpt/data/splits.py).

Writes <out>/<split>/shard-XXXXXX.tar, <out>/manifest.json, <out>/Mean.npy + Std.npy (train
split, over every source), <out>/quarantine.jsonl and what the evaluator stage needs from every
caption (<out>/evaluator_captions.json, evaluator_tagger.json: mgpt/stages/evaluator_captions.py;
see mgpt/data/shards.py for the layout
and the shard-count rule). Exit code 2 with a one-line reason when the options or the input are
unusable, including when more than --max-bad-fraction of the inputs are rejected.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from mgpt.data.shards import ShardBuildError, ShardBuildOptions, ShardRule, build_motion_shards
from mgpt.data.sources.merged import MergedSources, SourceSpec
from mgpt.data.sources.windows import DEFAULT_WINDOW_SECONDS
from mgpt.data.splits import (
    DEFAULT_GROUP_PATTERN,
    DEFAULT_SPLIT_NAMES,
    SplitRule,
    SplitRuleError,
    SplitTally,
    assign_splits,
    parse_ratios,
)
from mgpt.motion.skeleton import get_skeleton, skeleton_names
from mgpt.stages.evaluator_captions import write_evaluator_captions

_KIT_KINDS = {"kit", "kitml_json"}
# Readers of uncut takes, which cut them into windows (HumanML3D/KIT folders hold the benchmark's cuts).
WINDOWED_KINDS = ("bvh", "joints", "kitml_json")


def _option_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_reader_options(pairs: list[str]) -> dict[str, Any]:
    """['key=value', ...] -> {key: value}, values parsed as JSON when they are JSON."""
    options: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ShardBuildError(f"--option takes KEY=VALUE, got {pair!r}")
        options[key.strip()] = _option_value(value)
    return options


class _SourceAction(argparse.Action):
    """--source opens a new entry of args.sources: {"source": text, "options": [...]}."""

    def __call__(self, parser, namespace, values, option_string=None):
        namespace.sources = [*(namespace.sources or []), {"source": values, "options": []}]


class _OptionAction(argparse.Action):
    """--option joins the last --source, or the options for every source before the first one."""

    def __call__(self, parser, namespace, values, option_string=None):
        if namespace.sources:
            namespace.sources[-1]["options"].append(values)
        else:
            namespace.option = [*(namespace.option or []), values]


def source_specs(args: argparse.Namespace) -> list[SourceSpec]:
    """One SourceSpec per --source: kind, path, name and reader options (shared ones first)."""
    from mgpt.data.sources import SOURCE_KINDS

    if not args.sources:
        raise ShardBuildError("give at least one --source (KIND:PATH, or PATH with --kind)")
    shared = parse_reader_options(args.option or [])
    specs = []
    for entry in args.sources:
        kind, sep, path = entry["source"].partition(":")
        if not (sep and kind in SOURCE_KINDS):
            kind, path = args.kind, entry["source"]
        if not kind:
            raise ShardBuildError(f"source {entry['source']!r} needs a kind: write KIND:PATH or give --kind")
        options = {**shared, **parse_reader_options(entry["options"])}
        name = str(options.pop("name", ""))
        specs.append(SourceSpec(kind=kind, path=path, options=options, name=name))
    return specs


def apply_windowing(specs: list[SourceSpec], args: argparse.Namespace, min_frames: int) -> None:
    """--window-seconds / --stride-seconds / --no-window into the options of uncut sources
    (an option given to one source wins); the remainder rule uses the build's --min-frames."""
    if args.no_window and args.window_seconds is not None:
        raise ShardBuildError("--no-window and --window-seconds contradict each other")
    for spec in specs:
        if spec.kind not in WINDOWED_KINDS:
            if args.window_seconds is not None:
                raise ShardBuildError(
                    f"--window-seconds is for uncut sources ({', '.join(WINDOWED_KINDS)}); "
                    f"{spec.kind!r} folders keep their own cuts"
                )
            continue
        if args.no_window:
            spec.options.setdefault("window_seconds", None)
        elif args.window_seconds is not None:
            spec.options.setdefault("window_seconds", args.window_seconds)
        if args.stride_seconds is not None and not args.no_window:
            spec.options.setdefault("stride_seconds", args.stride_seconds)
        spec.options.setdefault("window_min_frames", min_frames)


def split_rule(args: argparse.Namespace) -> SplitRule:
    lists = {}
    for pair in args.split_file:
        split, sep, path = pair.partition("=")
        if not sep or not split or not path:
            raise ShardBuildError(f"--split-file takes SPLIT=PATH, got {pair!r}")
        lists[split] = path
    ratios = parse_ratios(args.split_ratios) if args.split_ratios else ()
    names = tuple(n.strip() for n in args.split_names.split(","))
    return SplitRule(
        ratios=ratios, names=names, group_pattern=args.split_group, lists=lists, default_split=args.default_split
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--kind", default=None, help="kind of sources given as plain PATH: humanml3d, kit, kitml_json, joints, bvh"
    )
    p.add_argument(
        "--source",
        action=_SourceAction,
        dest="sources",
        default=[],
        metavar="[KIND:]PATH",
        help="a raw source (repeatable: several sources make one shard set)",
    )
    p.add_argument("--out", required=True, help="output folder of the shard set")
    p.add_argument(
        "--option",
        action=_OptionAction,
        default=[],
        metavar="KEY=VALUE",
        help="reader option of the --source before it (before any: of every source); name=... names "
        "the source; VALUE is parsed as JSON when it is JSON",
    )
    p.add_argument(
        "--window-seconds",
        type=float,
        default=None,
        help=f"uncut sources: window length (default {DEFAULT_WINDOW_SECONDS:g} s)",
    )
    p.add_argument(
        "--stride-seconds", type=float, default=None, help="uncut sources: hop between windows (default: the window)"
    )
    p.add_argument(
        "--no-window", action="store_true", help="uncut sources: keep takes whole (long ones become too_long)"
    )
    p.add_argument(
        "--split-ratios",
        default=None,
        metavar="0.8,0.1,0.1",
        help="split unsplit sources by a stable hash of each id's group key",
    )
    p.add_argument("--split-names", default=",".join(DEFAULT_SPLIT_NAMES), help="names of the --split-ratios splits")
    p.add_argument(
        "--split-group",
        default=DEFAULT_GROUP_PATTERN,
        metavar="REGEX",
        help="group key of an id: the first match (or its first capture group); default: the id "
        "without its @window / #span suffix",
    )
    p.add_argument(
        "--split-file",
        action="append",
        default=[],
        metavar="SPLIT=PATH",
        help="id list of a split (repeatable; ids or group keys, one a line)",
    )
    p.add_argument(
        "--seed", type=int, default=ShardBuildOptions.seed, help="seed of the shuffle of samples across shards"
    )
    p.add_argument("--mirror", action="store_true", help="add mirrored M<id> copies the source lacks")
    limits = {name: (get_skeleton(name).min_frames, get_skeleton(name).max_kept_frames) for name in skeleton_names()}
    p.add_argument(
        "--min-frames",
        type=int,
        default=None,
        help="shortest motion kept; default: " + ", ".join(f"{lo} ({name})" for name, (lo, _) in limits.items()),
    )
    p.add_argument(
        "--max-frames",
        type=int,
        default=None,
        help="longest motion kept; default: " + ", ".join(f"{hi} ({name})" for name, (_, hi) in limits.items()),
    )
    p.add_argument("--require-captions", action="store_true", help="quarantine motions without captions")
    p.add_argument("--max-bad-fraction", type=float, default=ShardBuildOptions.max_bad_fraction)
    p.add_argument("--shards-per-split", type=int, default=None, help="override the shard-count rule")
    p.add_argument("--world-size", type=int, default=ShardRule.world_size, help="ranks the shard-count rule plans for")
    p.add_argument(
        "--workers-per-rank", type=int, default=ShardRule.workers_per_rank, help="loader workers the rule plans for"
    )
    p.add_argument(
        "--default-split", default=ShardBuildOptions.default_split, help="split of records whose source gives none"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing shard set in --out")
    return p


def resolve_options(args: argparse.Namespace) -> ShardBuildOptions:
    skeleton = "kit" if args.kind in _KIT_KINDS else "humanml3d"
    min_default, max_default = get_skeleton(skeleton).min_frames, get_skeleton(skeleton).max_kept_frames
    if args.shards_per_split is not None and args.shards_per_split < 1:
        raise ShardBuildError("--shards-per-split must be at least 1")
    if not 0.0 <= args.max_bad_fraction <= 1.0:
        raise ShardBuildError("--max-bad-fraction must lie in [0, 1]")
    return ShardBuildOptions(
        seed=args.seed,
        min_frames=args.min_frames if args.min_frames is not None else min_default,
        max_frames=args.max_frames if args.max_frames is not None else max_default,
        require_captions=args.require_captions,
        mirror=args.mirror,
        max_bad_fraction=args.max_bad_fraction,
        shards_per_split=args.shards_per_split,
        rule=ShardRule(world_size=args.world_size, workers_per_rank=args.workers_per_rank),
        default_split=args.default_split,
        overwrite=args.overwrite,
    )


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    from mgpt.data.sources import SourceConfigError

    try:
        specs = source_specs(args)
        args.kind = args.kind or specs[0].kind  # the frame limits follow the first source's skeleton
        options = resolve_options(args)
        apply_windowing(specs, args, options.min_frames)
        rule = split_rule(args)
        merged = MergedSources.open(specs)
        infos = [
            {
                "name": name,
                "kind": src.kind,
                "path": str(Path(src.options.path).resolve()),
                "options": json.loads(json.dumps(dataclasses.asdict(src.options), default=str)),
            }
            for name, src in merged.sources
        ]
        tally = SplitTally()  # filled while the build reads its inputs

        def source_info() -> dict:
            described = {"split_rule": rule.describe(tally)}
            return {**infos[0], **described} if len(infos) == 1 else {"sources": infos, **described}

        manifest = build_motion_shards(
            assign_splits(merged, rule, tally),
            args.out,
            options,
            source=source_info,
            command=["build_motion_shards.py", *argv],
            extras=write_evaluator_captions,
        )
    except (ShardBuildError, SourceConfigError, SplitRuleError) as exc:
        print(f"build_motion_shards: error: {exc}", file=sys.stderr)
        return 2
    total = manifest["counts"]["total"]
    bad = sum(total["quarantined"].values())
    per_split = ", ".join(f"{s}={v['samples']} in {len(v['shards'])} shards" for s, v in manifest["splits"].items())
    windows = manifest["windows"]
    cut = f"; {windows['parents']} long takes cut into {windows['samples']} windows" if windows["samples"] else ""
    print(
        f"build_motion_shards: read {total['read']}, wrote {total['written']} (+{total['mirrors_added']} mirrors), "
        f"quarantined {bad}{cut}; {per_split} -> {args.out}"
    )
    if rule.active:
        groups = ", ".join(f"{s}={len(keys)}" for s, keys in sorted(tally.groups.items()))
        print(
            f"build_motion_shards: split by --split-group {rule.group_pattern!r}: {len(tally.takes)} takes read, "
            f"in groups {groups}"
        )
    if tally.unmatched:
        print(unmatched_warning(rule, tally), file=sys.stderr)
    for split in empty_ratio_splits(rule, manifest):
        print(
            f"build_motion_shards: warning: split {split!r} got no sample: too few groups (--split-group) for "
            f"--split-ratios {args.split_ratios}; a stage that reads {split!r} will find nothing",
            file=sys.stderr,
        )
    return 0


def unmatched_warning(rule: SplitRule, tally: SplitTally) -> str:
    """A pattern written for other file names (e.g. the Bandai one on a user's own takes) would
    otherwise hold out single takes where the user asked for groups, without a word."""
    n, takes = len(tally.unmatched), len(tally.takes)
    how = f"none of the {n} takes" if n == takes else f"{takes - n} of {takes} takes"
    examples = ", ".join(repr(t) for t in sorted(tally.unmatched)[:3])
    return (
        f"build_motion_shards: warning: --split-group {rule.group_pattern!r} matched {how}; "
        f"{'these' if n == takes else f'the other {n}'} (e.g. {examples}) are each their own group, "
        "so those takes, not the groups the pattern names, are held out"
    )


def empty_ratio_splits(rule: SplitRule, manifest: dict[str, Any]) -> list[str]:
    """Splits given a share by --split-ratios that hold no sample. A warning, not a refusal: asking
    for a tiny share of a small source is legitimate, but validating on a missing split is not."""
    return [name for name, ratio in zip(rule.names, rule.ratios) if ratio > 0 and name not in manifest["splits"]]


if __name__ == "__main__":
    sys.exit(main())
