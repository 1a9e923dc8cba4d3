"""Compositional captions for procedural motions, with HumanML3D-style POS-tagged tokens.

A caption is a subject, one verb phrase per action segment and a connective between segments
("a person walks forward and then jumps twice"). Each family has several phrasings that only
say what its parameters make true (side, direction, speed, count), so captions vary in wording
but never contradict the motion.
"""

from __future__ import annotations

import numpy as np

from mgpt.data.procedural.grammar import Token, caption_line, number_word, realise, times_phrase
from mgpt.data.procedural.timeline import ActionSpec

# (tagged subject, gender: "m", "f" or "n")
SUBJECTS = (
    ("a/DET person/NOUN", "n"),
    ("a/DET person/NOUN", "n"),
    ("the/DET person/NOUN", "n"),
    ("someone/PRON", "n"),
    ("a/DET man/NOUN", "m"),
    ("the/DET man/NOUN", "m"),
    ("a/DET woman/NOUN", "f"),
    ("a/DET figure/NOUN", "n"),
    ("he/PRON", "m"),
    ("she/PRON", "f"),
)
POSSESSIVES = {"m": ("his/DET",), "f": ("her/DET",), "n": ("their/DET", "his/DET", "the/DET")}
_SPEED = {
    "slow": ("slowly/ADV", "at/ADP a/DET slow/ADJ pace/NOUN", "leisurely/ADV"),
    "normal": ("", "", "steadily/ADV"),
    "fast": ("quickly/ADV", "briskly/ADV", "fast/ADV", "at/ADP a/DET fast/ADJ pace/NOUN"),
}
_DIRECTION = {
    "forward": ("forward/ADV", "forwards/ADV", "straight/ADV ahead/ADV", "ahead/ADV"),
    "backward": ("backward/ADV", "backwards/ADV"),
}
_PATH = {
    "straight": ("", "", "in/ADP a/DET straight/ADJ line/NOUN"),
    **{
        side: (
            f"in/ADP a/DET curve/NOUN to/ADP the/DET {side}/NOUN",
            f"while/SCONJ curving/VERB=curve to/ADP the/DET {side}/NOUN",
            f"turning/VERB=turn gradually/ADV to/ADP the/DET {side}/NOUN",
            f"along/ADP a/DET path/NOUN that/PRON bends/VERB=bend {side}/ADV",
        )
        for side in ("left", "right")
    },
}


def _count(reps: int, rng: np.random.Generator, vague: str = "repeatedly/ADV") -> str:
    """A truthful repetition phrase; sometimes vague ("repeatedly") instead of the number."""
    if reps == 1:
        return str(rng.choice(["", "once/ADV"]))
    return vague if rng.random() < 0.25 else times_phrase(reps)


def _walk(a: dict, rng: np.random.Generator) -> list[str]:
    speed, dirn = str(rng.choice(_SPEED[a["speed"]])), str(rng.choice(_DIRECTION[a["direction"]]))
    path = str(rng.choice(_PATH[a["path"]]))
    verbs = ["{walk}", "{walk}", "{move}"]
    if a["speed"] == "slow":
        verbs.append("{stroll}")
    if a["speed"] == "fast":
        verbs.append("{hurry}")
    out = [f"{v} {dirn} {speed} {path}" for v in verbs]
    out.append(f"{{take}} a/DET few/ADJ steps/NOUN=step {dirn} {speed} {path}")
    out.append(f"{{walk}} {speed} {dirn} {path}")
    return out


def _run(a: dict, rng: np.random.Generator) -> list[str]:
    speed = str(rng.choice(_SPEED[a["speed"]]))
    path = str(rng.choice(_PATH[a["path"]]))
    out = [f"{{run}} forward/ADV {speed} {path}", f"{{run}} {speed} {path}", f"{{run}} ahead/ADV {path}"]
    out.append(f"{{jog}} forward/ADV {path}" if a["speed"] == "normal" else f"{{sprint}} forward/ADV {path}")
    return out


def _jump(a: dict, rng: np.random.Generator) -> list[str]:
    n = _count(a["reps"], rng)
    if a["mode"] == "forward":
        return [
            f"{{jump}} forward/ADV {n}",
            f"{{leap}} forward/ADV {n}",
            f"{{hop}} forward/ADV {n}",
            f"{{jump}} {n} with/ADP both/DET feet/NOUN=foot {{move}} forward/ADV",
        ]
    return [
        f"{{jump}} in/ADP place/NOUN {n}",
        f"{{jump}} up/ADP and/CCONJ down/ADP {n}",
        f"{{jump}} {n}",
        f"{{jump}} straight/ADV up/ADP {n}",
    ]


def _sidestep(a: dict, rng: np.random.Generator) -> list[str]:
    to = "to/ADP the/DET {side}/NOUN"
    steps = f"{number_word(a['steps'])}/NUM steps/NOUN=step"
    return [
        f"{{sidestep}} {to}",
        f"{{step}} sideways/ADV {to}",
        f"{{shuffle}} sideways/ADV {to}",
        f"{{move}} sideways/ADV {to}",
        f"{{take}} {steps} {to}",
        f"{{take}} {steps} sideways/ADV {to}",
    ]


def _turn(a: dict, rng: np.random.Generator) -> list[str]:
    if a["angle"] == 90:
        return [
            "{turn} to/ADP the/DET {side}/NOUN",
            "{turn} {side}/ADV",
            "{turn} to/ADP {poss} {side}/NOUN",
            "{rotate} ninety/NUM degrees/NOUN=degree to/ADP the/DET {side}/NOUN",
            "{turn} a/DET quarter/NOUN to/ADP the/DET {side}/NOUN",
        ]
    return [
        "{turn} around/ADV to/ADP the/DET {side}/NOUN",
        "{turn} around/ADV over/ADP {poss} {side}/ADJ shoulder/NOUN",
        "{turn} {side}/ADV to/PART face/VERB the/DET opposite/ADJ direction/NOUN",
        "{spin} around/ADV to/ADP the/DET {side}/NOUN",
        "{make} a/DET half/ADJ turn/NOUN to/ADP the/DET {side}/NOUN",
    ]


def _march(a: dict, rng: np.random.Generator) -> list[str]:
    return [
        "{march} in/ADP place/NOUN",
        "{march} on/ADP the/DET spot/NOUN",
        "{lift} {poss} knees/NOUN=knee high/ADV in/ADP place/NOUN",
        "{walk} in/ADP place/NOUN with/ADP high/ADJ knees/NOUN=knee",
        "{march} {poss} legs/NOUN=leg up/ADP and/CCONJ down/ADP",
    ]


def _jumping_jacks(a: dict, rng: np.random.Generator) -> list[str]:
    n = a["reps"]
    return [
        f"{{do}} {number_word(n)}/NUM jumping/VERB=jump jacks/NOUN=jack",
        "{do} jumping/VERB=jump jacks/NOUN=jack",
        "{perform} jumping/VERB=jump jacks/NOUN=jack",
        "{jump} while/SCONJ spreading/VERB=spread {poss} arms/NOUN=arm and/CCONJ legs/NOUN=leg",
        f"{{do}} jumping/VERB=jump jacks/NOUN=jack {times_phrase(n)}",
    ]


def _wave(a: dict, rng: np.random.Generator) -> list[str]:
    hand = "{poss} {side}/ADJ hand/NOUN"
    return [
        f"{{wave}} {hand}",
        f"{{wave}} with/ADP {hand}",
        "{raise} {poss} {side}/ADJ arm/NOUN and/CCONJ {wave}",
        f"{{wave}} {hand} above/ADP {{poss}} head/NOUN",
        f"{{wave}} hello/INTJ with/ADP {hand}",
        f"{{wave}} {hand} {_count(a['reps'], rng, 'back/ADV and/CCONJ forth/ADV')}",
    ]


def _kick(a: dict, rng: np.random.Generator) -> list[str]:
    n = _count(a["reps"], rng)
    return [
        f"{{kick}} with/ADP {{poss}} {{side}}/ADJ leg/NOUN {n}",
        f"{{kick}} {{poss}} {{side}}/ADJ leg/NOUN forward/ADV {n}",
        f"{{kick}} forward/ADV with/ADP {{poss}} {{side}}/ADJ foot/NOUN {n}",
        "{do} a/DET kick/NOUN with/ADP {poss} {side}/ADJ foot/NOUN"
        if a["reps"] == 1
        else f"{{kick}} {n} using/VERB=use {{poss}} {{side}}/ADJ leg/NOUN",
        f"{{swing}} {{poss}} {{side}}/ADJ leg/NOUN up/ADP in/ADP a/DET kick/NOUN {n}",
    ]


def _squat(a: dict, rng: np.random.Generator) -> list[str]:
    n = a["reps"]
    return [
        f"{{squat}} {times_phrase(n)}",
        f"{{do}} {number_word(n)}/NUM squats/NOUN=squat",
        "{do} squats/NOUN=squat",
        f"{{squat}} down/ADP and/CCONJ {{stand}} up/ADP {times_phrase(n)}",
        "{squat} down/ADP and/CCONJ up/ADP with/ADP {poss} arms/NOUN=arm out/ADV in/ADP front/NOUN",
        "{bend} {poss} knees/NOUN=knee and/CCONJ {squat} repeatedly/ADV",
    ]


def _punch(a: dict, rng: np.random.Generator) -> list[str]:
    n = a["reps"]
    punches = "a/DET punch/NOUN" if n == 1 else f"{number_word(n)}/NUM punches/NOUN=punch"
    return [
        f"{{punch}} with/ADP {{poss}} {{side}}/ADJ hand/NOUN {_count(n, rng)}",
        f"{{throw}} {punches} with/ADP {{poss}} {{side}}/ADJ fist/NOUN",
        "{punch} forward/ADV with/ADP {poss} {side}/ADJ arm/NOUN",
        f"{{throw}} {{side}}/ADJ {'jab' if n == 1 else 'jabs'}/NOUN=jab",
        f"{{jab}} forward/ADV with/ADP the/DET {{side}}/ADJ fist/NOUN {_count(n, rng)}",
    ]


def _clap(a: dict, rng: np.random.Generator) -> list[str]:
    n = a["reps"]
    return [
        "{clap} {poss} hands/NOUN=hand",
        f"{{clap}} {times_phrase(n)}",
        f"{{clap}} {{poss}} hands/NOUN=hand {times_phrase(n)}",
        "{clap} in/ADP front/NOUN of/ADP {poss} chest/NOUN",
        "{applaud}",
        "{clap} {poss} hands/NOUN=hand together/ADV repeatedly/ADV",
    ]


def _raise_arms(a: dict, rng: np.random.Generator) -> list[str]:
    n = _count(a["reps"], rng, "")
    if a["mode"] == "front":
        way = str(
            rng.choice(
                ["forward/ADV and/CCONJ up/ADP", "in/ADP front/NOUN and/CCONJ up/ADP", "up/ADP in/ADP front/NOUN"]
            )
        )
    else:
        way = str(
            rng.choice(["out/ADV to/ADP the/DET sides/NOUN=side and/CCONJ up/ADP", "sideways/ADV and/CCONJ up/ADP"])
        )
    return [
        f"{{raise}} both/DET arms/NOUN=arm {way} {n}",
        f"{{lift}} {{poss}} arms/NOUN=arm {way} above/ADP {{poss}} head/NOUN {n}",
        f"{{raise}} {{poss}} arms/NOUN=arm over/ADP {{poss}} head/NOUN {n}",
        f"{{put}} both/DET hands/NOUN=hand up/ADP {way} {n}",
        f"{{reach}} up/ADP with/ADP both/DET arms/NOUN=arm {n}",
    ]


def _crouch(a: dict, rng: np.random.Generator) -> list[str]:
    return [
        "{crouch} down/ADP and/CCONJ {stand} back/ADV up/ADP",
        "{squat} down/ADP low/ADV and/CCONJ {hold} the/DET position/NOUN",
        "{crouch} as/SCONJ if/SCONJ {sit} on/ADP a/DET chair/NOUN",
        "{sit} down/ADP on/ADP an/DET invisible/ADJ chair/NOUN and/CCONJ {get} back/ADV up/ADP",
        "{crouch} low/ADV for/ADP a/DET moment/NOUN",
        "{lower} {poss} body/NOUN into/ADP a/DET deep/ADJ crouch/NOUN",
    ]


def _bow(a: dict, rng: np.random.Generator) -> list[str]:
    return [
        "{bow}",
        "{bow} forward/ADV",
        "{bend} forward/ADV at/ADP the/DET waist/NOUN",
        "{take} a/DET bow/NOUN",
        "{bow} politely/ADV",
        "{lean} forward/ADV and/CCONJ {stand} back/ADV up/ADP straight/ADV",
    ]


def _balance(a: dict, rng: np.random.Generator) -> list[str]:
    return [
        "{stand} on/ADP {poss} {other}/ADJ leg/NOUN",
        "{raise} {poss} {side}/ADJ knee/NOUN",
        "{lift} the/DET {side}/ADJ leg/NOUN and/CCONJ {balance} on/ADP the/DET {other}/ADJ one/NOUN",
        "{balance} on/ADP one/NUM leg/NOUN",
        "{stand} on/ADP one/NUM leg/NOUN with/ADP {poss} arms/NOUN=arm out/ADV",
        "{lift} {poss} {side}/ADJ knee/NOUN up/ADP and/CCONJ {balance}",
    ]


PHRASES = {
    "walk": _walk,
    "run": _run,
    "jump": _jump,
    "sidestep": _sidestep,
    "turn": _turn,
    "march": _march,
    "jumping_jacks": _jumping_jacks,
    "wave": _wave,
    "kick": _kick,
    "squat": _squat,
    "punch": _punch,
    "clap": _clap,
    "raise_arms": _raise_arms,
    "crouch": _crouch,
    "bow": _bow,
    "balance": _balance,
}


def _slots(spec: ActionSpec, poss: str) -> dict[str, str]:
    side = spec.attrs.get("side", "left")
    return {"poss": poss, "side": side, "other": "right" if side == "left" else "left"}


def _verb_phrase(spec: ActionSpec, form: str, poss: str, rng: np.random.Generator) -> list[Token]:
    options = PHRASES[spec.family](spec.attrs, rng)
    return realise(str(rng.choice(options)), form, _slots(spec, poss))


# Connectives between two clauses: (tagged words, verb form of the second clause).
_CONNECTIVES = (
    ("and/CCONJ then/ADV", None),
    ("then/ADV", None),
    (",/PUNCT then/ADV", None),
    ("and/CCONJ after/ADP that/PRON", None),
    ("before/ADP", "ing"),
    ("and/CCONJ afterwards/ADV", None),
)


def describe(specs: list[ActionSpec], rng: np.random.Generator) -> tuple[str, list[str]]:
    """One caption (text, tagged tokens) for a motion made of `specs` in sequence."""
    subject, gender = SUBJECTS[int(rng.integers(len(SUBJECTS)))]
    poss = str(rng.choice(POSSESSIVES[gender]))
    style = rng.choice(["3s", "3s", "3s", "prog", "bare"])
    if style == "3s":
        head, form = realise(subject, "base", {}), "3s"
    elif style == "prog":
        head, form = realise(subject, "base", {}) + realise("is/AUX", "base", {}), "ing"
    else:
        head, form = [], "ing"
    tokens = list(head)
    if len(specs) > 1 and rng.random() < 0.3:
        tokens += realise("first/ADV", "base", {})
    for i, spec in enumerate(specs):
        clause_form = form
        if i > 0:
            words, forced = _CONNECTIVES[int(rng.integers(len(_CONNECTIVES)))]
            tokens += realise(words, "base", {})
            clause_form = forced or form
        tokens += _verb_phrase(spec, clause_form, poss, rng)
    return caption_line(tokens, str(rng.choice(["", "", "."])))


def caption_set(
    specs: list[ActionSpec], rng: np.random.Generator, count: int, max_tries: int = 40
) -> list[tuple[str, list[str]]]:
    """`count` distinct captions (fewer only if the grammar runs out of variants in `max_tries`)."""
    seen: dict[str, tuple[str, list[str]]] = {}
    for _ in range(max_tries):
        text, tags = describe(specs, rng)
        # A trailing period alone does not make a new caption.
        seen.setdefault(text.rstrip("."), (text, tags))
        if len(seen) >= count:
            break
    return list(seen.values())
