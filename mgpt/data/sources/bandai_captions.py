"""Captions for the Bandai Namco mocap datasets from their {content, style} labels.

Each clip's JSON gives indices into cfg/content_label.txt and cfg/style_label.txt, whose lines
look like `dataset-1_walk` / `dataset-1_tired`. A caption is made from a verb phrase for the
content and a manner phrase / adjective for the style, in a fixed list of phrasings, so the same
labels always give the same captions. Unknown labels fall back to their words.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from mgpt.data.records import Caption
from mgpt.data.sources.common import ItemRejected

# content -> third-person verb phrase (the performer's left/right)
_ACTIONS = {
    "walk": "walks",
    "run": "runs",
    "dash": "dashes forward",
    "walk-back": "walks backwards",
    "walk-left": "walks to the left",
    "walk-right": "walks to the right",
    "walk-turn-left": "walks and turns left",
    "walk-turn-right": "walks and turns right",
    "bow": "bows",
    "bye": "waves goodbye",
    "byebye": "waves goodbye with both hands",
    "guide": "gestures to show someone the way",
    "respond": "answers with a raised hand",
    "call": "calls someone over with a wave",
    "punch": "throws a punch",
    "kick": "kicks",
    "slash": "slashes with a sword",
    "dance-short": "dances briefly",
    "dance-long": "dances",
    "wave-both-hands": "waves both hands",
    "wave-left-hand": "waves the left hand",
    "wave-right-hand": "waves the right hand",
    "raise-up-both-hands": "raises both hands",
    "raise-up-left-hand": "raises the left hand",
    "raise-up-right-hand": "raises the right hand",
}

# The action word of a content label: the verb its captions are built on (lemma), which a caption
# of the motion must name to name the action ("walk-turn-left" -> "walk", "byebye" -> "wave").
ACTION_WORDS = {
    "walk": "walk",
    "run": "run",
    "dash": "dash",
    "walk-back": "walk",
    "walk-left": "walk",
    "walk-right": "walk",
    "walk-turn-left": "walk",
    "walk-turn-right": "walk",
    "bow": "bow",
    "bye": "wave",
    "byebye": "wave",
    "guide": "gesture",
    "respond": "answer",
    "call": "call",
    "punch": "punch",
    "kick": "kick",
    "slash": "slash",
    "dance-short": "dance",
    "dance-long": "dance",
    "wave-both-hands": "wave",
    "wave-left-hand": "wave",
    "wave-right-hand": "wave",
    "raise-up-both-hands": "raise",
    "raise-up-left-hand": "raise",
    "raise-up-right-hand": "raise",
}
# Bandai file names: dataset-<n>_<content>_<style>_<take>.bvh
_BANDAI_STEM = re.compile(r"dataset-\d+_([^_/]+)_([^_/]+)_\d+")


def labels_from_id(sample_id: str) -> tuple[str, str] | None:
    """(content, style) of a Bandai sample id (any folder prefix, window suffix), or None."""
    match = _BANDAI_STEM.search(sample_id)
    return (match.group(1), match.group(2)) if match else None


def names_action(caption: str, action_word: str) -> bool:
    """Whether a caption uses the action word in some inflection ("bows", "waving", "danced")."""
    stem = action_word[:-1] if action_word.endswith("e") else action_word
    forms = {
        action_word,
        action_word + "s",
        action_word + "es",
        action_word + "d",
        stem + "ing",
        stem + "ed",
        stem + stem[-1] + "ing",
        stem + stem[-1] + "ed",
    }
    return any(w in forms for w in re.findall(r"[a-z]+", caption.lower()))


# style -> (manner phrase, adjective for the person); "normal" has neither
_STYLES = {
    "normal": ("", ""),
    "happy": ("happily", "happy"),
    "sad": ("sadly", "sad"),
    "angry": ("angrily", "angry"),
    "proud": ("proudly", "proud"),
    "not-confident": ("without confidence", "timid"),
    "masculinity": ("in a masculine way", "masculine"),
    "masculine": ("in a masculine way", "masculine"),
    "feminine": ("in a feminine way", "feminine"),
    "childish": ("like a child", "childlike"),
    "youthful": ("in a youthful way", "youthful"),
    "old": ("like an old person", "elderly"),
    "elderly": ("like an elderly person", "elderly"),
    "tired": ("in a tired way", "tired"),
    "exhausted": ("in an exhausted way", "exhausted"),
    "active": ("energetically", "energetic"),
    "musical": ("like a performer in a musical", "theatrical"),
    "giant": ("like a giant", "heavy"),
    "chimpira": ("like a street thug", "swaggering"),
}


def _strip_prefix(label: str) -> str:
    """'dataset-1_walk' -> 'walk'."""
    return label.split("_", 1)[1] if "_" in label else label


def read_labels(cfg_dir: Path) -> tuple[list[str], list[str]]:
    """Content and style label lists (by line index) of a Bandai cfg/ folder."""

    def lines(name: str) -> list[str]:
        return [ln.strip() for ln in (cfg_dir / name).read_text(encoding="utf-8").splitlines() if ln.strip()]

    return lines("content_label.txt"), lines("style_label.txt")


def label_captions(content: str, style: str, count: int = 3) -> list[Caption]:
    """Up to `count` distinct captions for a content and style label (prefix optional)."""
    content, style = _strip_prefix(content), _strip_prefix(style)
    verb = _ACTIONS.get(content, f"performs a {content.replace('-', ' ')} motion")
    manner, adjective = _STYLES.get(style, (f"in a {style.replace('-', ' ')} style", style.replace("-", " ")))
    if manner:
        article = "an" if adjective[:1] in "aeiou" else "a"
        phrasings = [
            f"a person {verb} {manner}.",
            f"{article} {adjective} person {verb}.",
            f"someone {verb} {manner}.",
            f"the person, looking {adjective}, {verb}.",
        ]
    else:
        phrasings = [f"a person {verb}.", f"someone {verb}.", f"a person {verb} in an ordinary way."]
    return [Caption(text=t) for t in phrasings[: max(count, 1)]]


def clip_captions(label_file: Path, labels: tuple[list[str], list[str]], count: int) -> tuple[list[Caption], dict]:
    """Captions and label meta of one clip; ItemRejected when its label file is unusable."""
    try:
        data = json.loads(label_file.read_text(encoding="utf-8"))
        content, style = labels[0][int(data["content"])], labels[1][int(data["style"])]
    except FileNotFoundError:
        raise ItemRejected("missing_text", f"no label file {label_file}") from None
    except UnicodeDecodeError as err:
        raise ItemRejected("bad_encoding", f"{label_file}: {err}") from None
    except (json.JSONDecodeError, KeyError, IndexError, TypeError, ValueError) as err:
        raise ItemRejected("empty_caption", f"{label_file}: no usable content/style label ({err!r})") from None
    return label_captions(content, style, count), {"content": _strip_prefix(content), "style": _strip_prefix(style)}
