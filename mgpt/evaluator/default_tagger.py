"""The caption tagger shipped with mgpt, for captions that come without "word/POS" tokens.

Captions of BVH labels, KIT-ML JSON or a user's own texts carry no HumanML3D tokens, and when no
caption of a dataset is tagged there is nothing to fit a dataset tagger on. Then this one is
used: a `CaptionTagger` fitted offline on the captions of mgpt's procedural grammar
(mgpt/data/procedural/captions.py), whose words and tags the project wrote itself and may
redistribute. It is plain JSON in the package (`default_tagger.json`); refit it with

    python -m mgpt.evaluator.default_tagger fit            # writes mgpt/evaluator/default_tagger.json

and measure how often its tokens equal real HumanML3D tokens (word and POS both) with

    python -m mgpt.evaluator.default_tagger check ../shared/data/humanml3d_mini/texts

spaCy is not needed; a user who has it and a model can pass any tagger of their own
(`model.evaluator.tagger=...`, `mgpt-eval --tagger ...`).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from mgpt.data.procedural.generator import ProceduralConfig, plan_motion
from mgpt.evaluator.pos_tagger import CaptionTagger, TaggerError

DEFAULT_TAGGER_PATH = Path(__file__).with_name("default_tagger.json")
# Enough procedural motions for every family, parameter and phrasing of the grammar to occur
# many times (about 4 captions each).
FIT_MOTIONS = 4000


@lru_cache(maxsize=1)
def default_tagger() -> CaptionTagger:
    """The shipped tagger (loaded once per process)."""
    return CaptionTagger.load(DEFAULT_TAGGER_PATH)


def procedural_captions(num_motions: int = FIT_MOTIONS, seed: int = 0) -> list[tuple[str, list[str]]]:
    """(text, tokens) of the captions the procedural grammar writes for `num_motions` motions."""
    cfg = ProceduralConfig(num_motions=num_motions, seed=seed)
    return [(c.text, list(c.tokens)) for i in range(num_motions) for c in plan_motion(i, cfg).captions]


def fit_default(num_motions: int = FIT_MOTIONS, seed: int = 0) -> CaptionTagger:
    tagger, _ = CaptionTagger.fit(procedural_captions(num_motions, seed), seed=seed)
    return tagger


@dataclass
class Agreement:
    captions: int = 0
    tokens: int = 0
    same_token: int = 0  # lemma and POS equal
    same_pos: int = 0

    def line(self) -> str:
        return (
            f"default_tagger agreement: captions={self.captions} tokens={self.tokens} "
            f"token={self.same_token / max(self.tokens, 1):.3f} pos={self.same_pos / max(self.tokens, 1):.3f}"
        )


def agreement(tagger: CaptionTagger, texts_dir: str | Path) -> Agreement:
    """How often the tagger's tokens equal the dataset's, over captions whose word count matches."""
    result = Agreement()
    for path in sorted(Path(texts_dir).glob("*.txt")):
        for line in path.read_text(encoding="utf-8").splitlines():
            parts = line.split("#")
            if len(parts) < 2 or not parts[1].strip():
                continue
            reference, ours = parts[1].split(), tagger.tag(parts[0])
            if len(reference) != len(ours):
                continue  # the dataset split the words differently; nothing to compare one to one
            result.captions += 1
            result.tokens += len(ours)
            result.same_token += sum(a.lower() == b.lower() for a, b in zip(ours, reference))
            result.same_pos += sum(a.rpartition("/")[2] == b.rpartition("/")[2] for a, b in zip(ours, reference))
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mgpt.evaluator.default_tagger", description=__doc__.split("\n\n")[0]
    )
    sub = parser.add_subparsers(dest="command", required=True)
    fit = sub.add_parser("fit", help="fit on the procedural grammar's captions and write the JSON")
    fit.add_argument("--out", default=str(DEFAULT_TAGGER_PATH))
    fit.add_argument("--motions", type=int, default=FIT_MOTIONS)
    check = sub.add_parser("check", help="token agreement with a HumanML3D texts/ folder")
    check.add_argument("texts")
    check.add_argument("--tagger", default=str(DEFAULT_TAGGER_PATH))
    args = parser.parse_args(argv)
    try:
        if args.command == "fit":
            fit_default(args.motions).save(args.out)
            print(f"default_tagger: wrote {args.out}")
        else:
            print(agreement(CaptionTagger.load(args.tagger), args.texts).line())
    except (TaggerError, OSError) as err:
        print(f"default_tagger: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
