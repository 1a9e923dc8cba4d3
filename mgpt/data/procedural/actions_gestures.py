"""Action families done on the spot: wave, kick, squat, punch, clap, raise arms, crouch, bow,
balance on one leg. Same contract as `actions_locomotion`: sample a spec, build neutral-ended curves.
"""

from __future__ import annotations

import numpy as np

from mgpt.data.procedural.actions_locomotion import LEFT, RIGHT, side_index
from mgpt.data.procedural.kinematics import PoseCurves
from mgpt.data.procedural.timeline import (
    ActionSpec,
    bump,
    deg,
    envelope,
    fit_frames,
    keyframes,
    seconds,
    split_padding,
)


def _repeated(
    rng: np.random.Generator,
    family: str,
    lo: int,
    hi: int,
    reps: int,
    period: float,
    extra: float,
    attrs: dict,
    style: dict,
) -> ActionSpec:
    """Spec of `reps` repetitions of `period` frames plus `extra` frames, cut down to fit `hi`."""
    while reps > 1 and reps * period + extra > hi:
        reps -= 1
    active = reps * period + extra
    frames = fit_frames(rng, active, lo, hi)
    style.update(period=period, pad=split_padding(rng, frames, int(active)))
    return ActionSpec(family, frames, {**attrs, "reps": reps}, style)


def _fit_hold(style: dict, ramp: str, hi: int) -> None:
    """Shorten a held pose so that one repetition still fits a short segment."""
    style["hold"] = min(style["hold"], max(4.0, hi - 2 * style[ramp] - 10))


def _stance_feet(curves: PoseCurves, legs: tuple[int, ...]) -> None:
    """Keep the soles of planted legs level: the ankle cancels the hip and knee pitch."""
    s = curves.side
    for k in legs:
        s["ankle"][k] += s["hip_flex"][k] - s["knee"][k]


def sample_wave(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    side = str(rng.choice(["left", "right"]))
    style = {"raise": rng.uniform(8, 12), "abd": rng.uniform(145, 165), "swing": rng.uniform(25, 40)}
    period = rng.uniform(8, 13)
    return _repeated(
        rng, "wave", lo, hi, int(rng.integers(2, 7)), period, 2 * style["raise"] + 4, {"side": side}, style
    )


def build_wave(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    k = side_index(spec.attrs["side"])
    start = st["pad"] + 2
    hold = spec.attrs["reps"] * st["period"]
    env = envelope(n, start, start + 2 * st["raise"] + hold, st["raise"])
    s = curves.side
    s["shoulder_abd"][k] += deg(st["abd"]) * env
    s["elbow"][k] += deg(25) * env
    t = np.arange(n) - (start + st["raise"])
    wave = np.where((t >= 0) & (t <= hold), np.sin(2 * np.pi * t / st["period"]), 0.0)
    s["elbow_swing"][k] += env * deg(15) + deg(st["swing"]) * wave
    curves.center["spine_side"] += (1.0 if k == RIGHT else -1.0) * deg(5) * env
    return curves


def sample_kick(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    side = str(rng.choice(["left", "right"]))
    style = {"height": rng.uniform(65, 100), "gap": rng.uniform(4, 10)}
    period = rng.uniform(16, 22)
    return _repeated(rng, "kick", lo, hi, int(rng.integers(1, 3)), period + style["gap"], 4, {"side": side}, style)


def build_kick(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    k = side_index(spec.attrs["side"])
    swing = st["period"] - st["gap"]
    hip_keys, knee_keys = [(0.0, 0.0)], [(0.0, 0.0)]
    for i in range(spec.attrs["reps"]):
        t0 = st["pad"] + 2 + i * st["period"]
        hip_keys += [(t0, 0), (t0 + 0.3 * swing, -20), (t0 + 0.55 * swing, st["height"]), (t0 + swing, 0)]
        knee_keys += [(t0, 0), (t0 + 0.3 * swing, 70), (t0 + 0.55 * swing, 5), (t0 + 0.75 * swing, 40), (t0 + swing, 0)]
    hip = deg(keyframes(n, hip_keys))
    s["hip_flex"][k] += hip
    s["knee"][k] += deg(keyframes(n, knee_keys))
    s["ankle"][k] += deg(20) * np.clip(hip / deg(60), 0, 1)
    active = envelope(n, st["pad"], st["pad"] + 4 + spec.attrs["reps"] * st["period"], 4)
    for arm in (LEFT, RIGHT):
        s["shoulder_abd"][arm] += deg(30) * active
        s["elbow"][arm] += deg(30) * active
    curves.center["spine_flex"] -= 0.15 * np.maximum(hip, 0)
    curves.stance[active > 0] = 1 - k
    return curves


def sample_squat(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    style = {"hip": rng.uniform(80, 100), "knee": rng.uniform(95, 115)}
    period = rng.uniform(26, 40)
    return _repeated(rng, "squat", lo, hi, int(rng.integers(2, 6)), period, 4, {}, style)


def build_squat(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    down = np.zeros(n)
    for i in range(spec.attrs["reps"]):
        down += bump(n, st["pad"] + 2 + i * st["period"], st["period"])
    arms = envelope(n, st["pad"], st["pad"] + 4 + spec.attrs["reps"] * st["period"], 6)
    for k in (LEFT, RIGHT):
        s["hip_flex"][k] += deg(st["hip"]) * down
        s["knee"][k] += deg(st["knee"]) * down
        s["shoulder_flex"][k] += deg(85) * arms
    curves.center["spine_flex"] += deg(25) * down
    _stance_feet(curves, (LEFT, RIGHT))
    return curves


def sample_punch(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    side = str(rng.choice(["left", "right"]))
    style = {"strike": rng.uniform(3, 5), "recoil": rng.uniform(5, 8), "guard": rng.uniform(6, 10)}
    period = style["strike"] + style["recoil"] + rng.uniform(3, 8)
    return _repeated(
        rng, "punch", lo, hi, int(rng.integers(1, 5)), period, 2 * style["guard"] + 4, {"side": side}, style
    )


def build_punch(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    k = side_index(spec.attrs["side"])
    start = st["pad"] + 2
    first = start + st["guard"]
    guard = envelope(n, start, first + spec.attrs["reps"] * st["period"] + st["guard"], st["guard"])
    keys = [(0.0, 0.0)]
    for i in range(spec.attrs["reps"]):
        t0 = first + i * st["period"]
        keys += [(t0, 0.0), (t0 + st["strike"], 1.0), (t0 + st["strike"] + st["recoil"], 0.0)]
    strike = keyframes(n, keys)
    for arm in (LEFT, RIGHT):
        s["shoulder_flex"][arm] += deg(20) * guard
        s["elbow"][arm] += deg(120) * guard
        s["shoulder_horiz"][arm] += deg(15) * guard
    s["shoulder_flex"][k] += deg(65) * strike
    s["elbow"][k] -= deg(115) * strike
    s["shoulder_horiz"][k] += deg(5) * strike
    # The torso twists away from the punching arm's side to drive it forward.
    curves.center["spine_twist"] += (-1.0 if k == LEFT else 1.0) * deg(20) * strike
    return curves


def sample_clap(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    style = {"raise": rng.uniform(7, 10), "flex": rng.uniform(55, 75)}
    period = rng.uniform(7, 11)
    return _repeated(rng, "clap", lo, hi, int(rng.integers(3, 9)), period, 2 * style["raise"] + 4, {}, style)


def build_clap(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    start = st["pad"] + 2
    hold = spec.attrs["reps"] * st["period"]
    env = envelope(n, start, start + 2 * st["raise"] + hold, st["raise"])
    t = np.arange(n) - (start + st["raise"])
    # Hands meet at the midline (horizontal 40 deg) and open to 15 deg between claps.
    beat = np.where((t >= 0) & (t <= hold), 0.5 - 0.5 * np.cos(2 * np.pi * t / st["period"]), 0.0)
    for k in (LEFT, RIGHT):
        s["shoulder_flex"][k] += deg(st["flex"]) * env
        s["elbow"][k] += deg(45) * env
        s["shoulder_horiz"][k] += env * deg(42) - deg(25) * beat
    return curves


def sample_raise_arms(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    mode = str(rng.choice(["front", "side"]))
    style = {"raise": rng.uniform(12, 18), "hold": rng.uniform(8, 25), "angle": rng.uniform(160, 175)}
    _fit_hold(style, "raise", hi)
    return _repeated(
        rng,
        "raise_arms",
        lo,
        hi,
        int(rng.integers(1, 3)),
        2 * style["raise"] + style["hold"] + 3,
        4,
        {"mode": mode},
        style,
    )


def build_raise_arms(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    up = np.zeros(n)
    for i in range(spec.attrs["reps"]):
        t0 = st["pad"] + 2 + i * st["period"]
        up += envelope(n, t0, t0 + 2 * st["raise"] + st["hold"], st["raise"])
    channel = "shoulder_flex" if spec.attrs["mode"] == "front" else "shoulder_abd"
    for k in (LEFT, RIGHT):
        curves.side[channel][k] += deg(st["angle"]) * up
    curves.center["head_nod"] -= deg(10) * up
    return curves


def sample_crouch(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    style = {
        "down": rng.uniform(14, 22),
        "hold": rng.uniform(seconds(1.5), seconds(3.5)),
        "hip": rng.uniform(105, 120),
        "knee": rng.uniform(125, 140),
    }
    _fit_hold(style, "down", hi)
    return _repeated(rng, "crouch", lo, hi, 1, 2 * style["down"] + style["hold"], 4, {}, style)


def build_crouch(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    t0 = st["pad"] + 2
    down = envelope(n, t0, t0 + 2 * st["down"] + st["hold"], st["down"])
    for k in (LEFT, RIGHT):
        s["hip_flex"][k] += deg(st["hip"]) * down
        s["knee"][k] += deg(st["knee"]) * down
        s["shoulder_flex"][k] += deg(45) * down
        s["elbow"][k] += deg(50) * down
    curves.center["spine_flex"] += deg(40) * down
    curves.center["head_nod"] -= deg(20) * down
    _stance_feet(curves, (LEFT, RIGHT))
    return curves


def sample_bow(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    style = {"down": rng.uniform(12, 18), "hold": rng.uniform(5, 25), "angle": rng.uniform(50, 80)}
    _fit_hold(style, "down", hi)
    return _repeated(rng, "bow", lo, hi, 1, 2 * style["down"] + style["hold"], 4, {}, style)


def build_bow(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    t0 = st["pad"] + 2
    down = envelope(n, t0, t0 + 2 * st["down"] + st["hold"], st["down"])
    curves.center["spine_flex"] += deg(st["angle"]) * down
    curves.center["head_nod"] += deg(15) * down
    for k in (LEFT, RIGHT):
        # Hips fold a little too, so the bow pivots at the waist and the seat moves back.
        curves.side["hip_flex"][k] += deg(0.3 * st["angle"]) * down
    _stance_feet(curves, (LEFT, RIGHT))
    return curves


def sample_balance(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    side = str(rng.choice(["left", "right"]))
    style = {
        "lift": rng.uniform(12, 18),
        "hold": rng.uniform(seconds(1.5), seconds(3.5)),
        "hip": rng.uniform(70, 90),
        "knee": rng.uniform(80, 100),
        "arms": rng.uniform(60, 90),
    }
    _fit_hold(style, "lift", hi)
    return _repeated(rng, "balance", lo, hi, 1, 2 * style["lift"] + style["hold"], 4, {"side": side}, style)


def build_balance(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    k = side_index(spec.attrs["side"])
    t0 = st["pad"] + 2
    up = envelope(n, t0, t0 + 2 * st["lift"] + st["hold"], st["lift"])
    s["hip_flex"][k] += deg(st["hip"]) * up
    s["knee"][k] += deg(st["knee"]) * up
    for arm in (LEFT, RIGHT):
        s["shoulder_abd"][arm] += deg(st["arms"]) * up
    curves.stance[up > 0] = 1 - k
    return curves
