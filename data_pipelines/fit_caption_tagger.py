"""Fit the evaluator's caption tagger on captions that carry HumanML3D "word/POS" tokens.

    python -m data_pipelines.fit_caption_tagger --texts data/procedural/raw/texts --out tagger.json
    mgpt-train stage=evaluator data.shards=data/bandai/shards model.evaluator.tagger=tagger.json

The evaluator reads captions as lemma/POS tokens. Sources whose captions have none (BVH labels
turned into sentences, for one) need a tagger; the evaluator stage fits one on the training
captions only when some of them are tagged. This fits it on another folder of tagged caption
files (HumanML3D's `texts/`, or the procedural dataset's) and saves it as JSON for
`model.evaluator.tagger`. Same files and seed, same tagger.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mgpt.data.sources.captions import read_caption_file
from mgpt.eval.pos_tagger import CaptionTagger


def tagged_captions(texts: Path) -> list[tuple[str, list[str]]]:
    pairs = []
    for path in sorted(texts.glob("*.txt")):
        pairs += [(c.text, list(c.tokens)) for c in read_caption_file(path).captions if c.tokens]
    return pairs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--texts", type=Path, required=True, help="folder of HumanML3D-format caption files")
    parser.add_argument("--out", type=Path, required=True, help="tagger JSON to write")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    pairs = tagged_captions(args.texts) if args.texts.is_dir() else []
    if not pairs:
        print(f"fit_caption_tagger: error: no tagged captions in {args.texts}/*.txt", file=sys.stderr)
        return 2
    tagger, report = CaptionTagger.fit(pairs, seed=args.seed)
    tagger.save(args.out)
    print(f"fit_caption_tagger: {report.aligned} captions aligned, {report.skipped} skipped -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
