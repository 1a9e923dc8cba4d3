"""Caption tokens -> word vectors and part-of-speech one-hots, as the T2M evaluator reads them.

A caption reaches the evaluator as HumanML3D-style tokens "lemma/POS" (see `Caption.tokens`, or
`mgpt.evaluator.pos_tagger.CaptionTagger` for generated captions). Each token becomes the word's
vector and a 15-way one-hot: the universal POS tag, except that a fixed set of motion-relevant
words (directions, body parts, objects, actions, manners) get a class of their own, and words
outside the vocabulary become "unk" with class OTHER. A caption is framed by "sos"/"eos" and
padded with "unk" to `max_words + 2` tokens, which is what the official evaluator was trained on.

The word list of the official evaluator is a pickle. `load_word_list` reads it with an unpickler
that builds only lists, dicts, strings and numbers, so a crafted file cannot run code.
"""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

POS_CATEGORIES = (
    "VERB",
    "NOUN",
    "DET",
    "ADP",
    "NUM",
    "AUX",
    "PRON",
    "ADJ",
    "ADV",
    "Loc_VIP",
    "Body_VIP",
    "Obj_VIP",
    "Act_VIP",
    "Desc_VIP",
    "OTHER",
)
POS_INDEX = {name: i for i, name in enumerate(POS_CATEGORIES)}

# Words that override their tagged POS with a class of their own (the evaluator's convention).
VIP_WORDS: dict[str, frozenset[str]] = {
    "Loc_VIP": frozenset(
        [
            "left",
            "right",
            "clockwise",
            "counterclockwise",
            "anticlockwise",
            "forward",
            "back",
            "backward",
            "up",
            "down",
            "straight",
            "curve",
        ]
    ),
    "Body_VIP": frozenset(
        ["arm", "chin", "foot", "feet", "face", "hand", "mouth", "leg", "waist", "eye", "knee", "shoulder", "thigh"]
    ),
    "Obj_VIP": frozenset(
        ["stair", "dumbbell", "chair", "window", "floor", "car", "ball", "handrail", "baseball", "basketball"]
    ),
    "Act_VIP": frozenset(
        [
            "walk",
            "run",
            "swing",
            "pick",
            "bring",
            "kick",
            "put",
            "squat",
            "throw",
            "hop",
            "dance",
            "jump",
            "turn",
            "stumble",
            "stop",
            "sit",
            "lift",
            "lower",
            "raise",
            "wash",
            "stand",
            "kneel",
            "stroll",
            "rub",
            "bend",
            "balance",
            "flap",
            "jog",
            "shuffle",
            "lean",
            "rotate",
            "spin",
            "spread",
            "climb",
        ]
    ),
    "Desc_VIP": frozenset(
        [
            "slowly",
            "carefully",
            "fast",
            "careful",
            "slow",
            "quickly",
            "happy",
            "angry",
            "sad",
            "happily",
            "angrily",
            "sadly",
        ]
    ),
}
_VIP_OF_WORD = {word: cls for cls, words in VIP_WORDS.items() for word in words}

START, END, UNKNOWN = "sos", "eos", "unk"


class WordFileError(ValueError):
    """A word-list or word-vector file is missing, malformed or not allowed to be unpickled."""


_ALLOWED_GLOBALS = {("builtins", "list"), ("builtins", "dict"), ("builtins", "str"), ("builtins", "int")}


class _PlainDataUnpickler(pickle.Unpickler):
    """Unpickler that resolves no global beyond the built-in list, dict, str and int types.

    Pickle builds lists, dicts, tuples, strings and numbers with dedicated opcodes; anything else
    (functions, classes, `os.system`, numpy arrays) must be looked up through `find_class`,
    which is where it is refused.
    """

    def find_class(self, module: str, name: str) -> type:
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise WordFileError(f"refusing to unpickle {module}.{name}: only plain lists/dicts of words are allowed")


def load_plain_pickle(path: str | Path) -> object:
    """Unpickle a file that may only contain lists, dicts, tuples, strings and numbers."""
    path = Path(path)
    if not path.is_file():
        raise WordFileError(f"word file {path} does not exist")
    data = path.read_bytes()
    try:
        return _PlainDataUnpickler(io.BytesIO(data)).load()
    except WordFileError:
        raise
    except Exception as err:  # a truncated or non-pickle file: report it, whatever pickle raised
        raise WordFileError(f"{path} is not a readable pickle: {err}") from err


def load_word_list(path: str | Path) -> list[str]:
    """A pickled list of words (`our_vab_words.pkl`), or a dict word -> row (`our_vab_idx.pkl`)."""
    obj = load_plain_pickle(path)
    if isinstance(obj, dict):
        if not all(isinstance(k, str) and isinstance(v, int) for k, v in obj.items()):
            raise WordFileError(f"{path}: expected a dict of word -> int row")
        words = [""] * len(obj)
        for word, row in obj.items():
            if not 0 <= row < len(obj) or words[row]:
                raise WordFileError(f"{path}: rows are not a permutation of 0..{len(obj) - 1}")
            words[row] = word
        return words
    if isinstance(obj, list) and all(isinstance(w, str) for w in obj):
        return obj
    raise WordFileError(f"{path}: expected a list of words or a dict word -> row, got {type(obj).__name__}")


@dataclass
class WordVocabulary:
    """Words and, when loaded from a file, their vectors (rows in word order)."""

    words: list[str]
    vectors: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.index = {w: i for i, w in enumerate(self.words)}
        for marker in (START, END, UNKNOWN):
            if marker not in self.index:
                raise WordFileError(f"vocabulary lacks the marker word {marker!r}")
        if self.vectors is not None and self.vectors.shape[0] != len(self.words):
            raise WordFileError(f"{self.vectors.shape[0]} vectors for {len(self.words)} words")

    @classmethod
    def from_files(cls, words_pkl: str | Path, vectors_npy: str | Path | None = None) -> WordVocabulary:
        words = load_word_list(words_pkl)
        vectors = None
        if vectors_npy is not None:
            if not Path(vectors_npy).is_file():
                raise WordFileError(f"word-vector file {vectors_npy} does not exist")
            vectors = np.load(vectors_npy, allow_pickle=False).astype(np.float32)
        return cls(words, vectors)

    @classmethod
    def from_folder(cls, folder: str | Path, vectors_name: str = "our_vab_data_glove6B_50d.npy") -> WordVocabulary:
        """The evaluator's folder layout: `our_vab_words.pkl` + `<vectors_name>`."""
        folder = Path(folder)
        missing = [n for n in ("our_vab_words.pkl", vectors_name) if not (folder / n).is_file()]
        if missing:
            raise WordFileError(f"word-vector folder {folder} lacks {', '.join(missing)}")
        return cls.from_files(folder / "our_vab_words.pkl", folder / vectors_name)

    def __len__(self) -> int:
        return len(self.words)


def pos_class(word: str, tag: str) -> int:
    """The one-hot index of a token: its VIP class if it has one, else its tag, else OTHER."""
    vip = _VIP_OF_WORD.get(word)
    if vip is not None:
        return POS_INDEX[vip]
    return POS_INDEX.get(tag, POS_INDEX["OTHER"])


@dataclass
class EncodedCaptions:
    """A batch of captions: word ids (B, L), POS one-hots (B, L, 15), lengths with markers (B,)."""

    word_ids: torch.Tensor
    pos_onehot: torch.Tensor
    lengths: torch.Tensor


def encode_caption(tokens: list[str], vocab: WordVocabulary, max_words: int = 20) -> tuple[list[int], list[int]]:
    """Word ids and POS classes of one caption, framed by sos/eos, unpadded.

    tokens: "word/POS" strings; a token without "/POS" is tagged OTHER.
    """
    ids, classes = [vocab.index[START]], [POS_INDEX["OTHER"]]
    for token in tokens[:max_words]:
        word, _, tag = token.rpartition("/") if "/" in token else (token, "", "OTHER")
        word = word.lower()
        if word in vocab.index:
            ids.append(vocab.index[word])
            classes.append(pos_class(word, tag))
        else:
            ids.append(vocab.index[UNKNOWN])
            classes.append(POS_INDEX["OTHER"])
    ids.append(vocab.index[END])
    classes.append(POS_INDEX["OTHER"])
    return ids, classes


def encode_captions(batch: list[list[str]], vocab: WordVocabulary, max_words: int = 20) -> EncodedCaptions:
    """Encode captions padded with "unk"/OTHER to `max_words + 2`."""
    return pad_encoded([encode_caption(tokens, vocab, max_words) for tokens in batch], vocab, max_words)


def pad_encoded(encoded: list[tuple[list[int], list[int]]], vocab: WordVocabulary, max_words: int) -> EncodedCaptions:
    """A batch of encode_caption results, padded with "unk"/OTHER to `max_words + 2`."""
    # Padded as lists first, then one tensor and one one-hot for the batch: a tensor and a one-hot
    # per caption were a third of the evaluator loader's time.
    width = max_words + 2
    ids, classes = [], []
    for word_ids, caption_classes in encoded:
        pad = width - len(word_ids)
        ids.append(word_ids + [vocab.index[UNKNOWN]] * pad)
        classes.append(caption_classes + [POS_INDEX["OTHER"]] * pad)
    shape = (len(encoded), width)  # also for an empty batch
    pos = torch.nn.functional.one_hot(torch.tensor(classes, dtype=torch.long).reshape(shape), len(POS_CATEGORIES))
    lengths = torch.tensor([len(word_ids) for word_ids, _ in encoded], dtype=torch.long)
    return EncodedCaptions(torch.tensor(ids, dtype=torch.long).reshape(shape), pos.float(), lengths)
