"""Action families that move the feet: walk, run, jump, sidestep, turn, march, jumping jacks.

Every `sample_*` draws the parameters of one segment of at most `hi` joint frames; every
`build_*` turns a spec into pose curves that start and end in the neutral stance, so two
segments can follow each other.
"""

from __future__ import annotations

import numpy as np

from mgpt.data.procedural.kinematics import FPS, PoseCurves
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

LEG_LENGTH = 0.83  # thigh + shin of the target skeleton (m), ties a run's flight speed to its stride
LEFT, RIGHT = 0, 1
_LANDING_LAG = 0.1  # radians of gait phase between the hip's turning point and foot strike
_KNEE_SHAPE = 1.5  # exponent of the knee bend over the swing (lower = quicker foot lift)
_SWING_TOE_UP = 45.0  # degrees of ankle dorsiflexion while a foot swings (toes clear the floor)


def side_index(side: str) -> int:
    return LEFT if side == "left" else RIGHT


def lift_leg(curves: PoseCurves, k: int, amount: np.ndarray) -> None:
    """Raise leg k's foot (amount 1 = about 8 cm) by bending hip and knee, sole kept level."""
    curves.side["hip_flex"][k] += deg(25) * amount
    curves.side["knee"][k] += deg(50) * amount
    curves.side["ankle"][k] += deg(25 - 50) * amount


def _gait(curves: PoseCurves, env: np.ndarray, phase: np.ndarray, style: dict[str, float]) -> None:
    """Alternating leg and arm swing; the knee bends while its leg swings through.

    Walking forward (phase increasing) or backward (decreasing), a leg is in stance while
    cos(phase - lag) < 0: its hip angle then moves against the direction of travel. The lag
    keeps the knee bent a little past the end of the swing, so the foot lands once it has
    stopped moving forward in the world rather than while it still swings.
    """
    s = curves.side
    lag = _LANDING_LAG if np.all(np.diff(phase) >= 0) else -_LANDING_LAG
    curves.stance = np.where(env > 0.05, np.where(np.cos(phase - lag) < 0, LEFT, RIGHT), np.nan).astype(np.float64)
    for k, offset in ((LEFT, 0.0), (RIGHT, np.pi)):
        ph = phase + offset
        hip = env * deg(style["hip_amp"]) * np.sin(ph)
        knee = env * deg(style["knee_amp"]) * np.maximum(0.0, np.cos(ph - lag)) ** _KNEE_SHAPE
        s["hip_flex"][k] += hip
        s["knee"][k] += knee
        swing = env * np.maximum(0.0, np.cos(ph - lag)) ** 0.5
        # Cancel the leg's pitch at the ankle so the sole stays near level, toes up in the swing.
        s["ankle"][k] += hip - knee - deg(_SWING_TOE_UP) * swing
        # Arms swing against the leg of the same side.
        s["shoulder_flex"][k] += -env * deg(style["arm_amp"]) * np.sin(ph)
        s["elbow"][k] += env * deg(style["elbow_bend"])


def sample_walk(rng: np.random.Generator, lo: int, hi: int, run: bool = False) -> ActionSpec:
    if run:
        speed = str(rng.choice(["normal", "fast"]))
        direction = "forward"
        cadence = {"normal": (1.25, 1.4), "fast": (1.4, 1.6)}[speed]
        hip = {"normal": (32, 38), "fast": (38, 45)}[speed]
        style = {"knee_amp": rng.uniform(80, 100), "arm_amp": rng.uniform(25, 35), "elbow_bend": rng.uniform(75, 95)}
        style["lean"] = rng.uniform(8, 14)
    else:
        speed = str(rng.choice(["slow", "normal", "fast"]))
        direction = str(rng.choice(["forward", "forward", "backward"]))
        cadence = {"slow": (0.65, 0.78), "normal": (0.8, 0.92), "fast": (0.95, 1.1)}[speed]
        hip = {"slow": (16, 20), "normal": (21, 26), "fast": (26, 31)}[speed]
        style = {"knee_amp": rng.uniform(40, 55), "arm_amp": rng.uniform(12, 22), "elbow_bend": rng.uniform(10, 25)}
        style["lean"] = rng.uniform(0, 4) if speed != "fast" else rng.uniform(4, 8)
    path = str(rng.choice(["straight", "straight", "left", "right"]))
    # Backward steps are shorter and slower than forward ones.
    style["cadence"] = rng.uniform(*cadence) * (0.8 if direction == "backward" else 1.0)
    style["hip_amp"] = rng.uniform(*hip) * (0.7 if direction == "backward" else 1.0)
    style["turn_rate"] = rng.uniform(12, 22)  # degrees per second on a curved path
    frames = int(rng.integers(min(max(lo, 50 if run else 60), hi), hi + 1))
    attrs = {"speed": speed, "direction": direction, "path": path}
    return ActionSpec("run" if run else "walk", frames, attrs, style)


def build_walk(spec: ActionSpec) -> PoseCurves:
    n, st, at = spec.frames, spec.style, spec.attrs
    curves = PoseCurves(n)
    env = envelope(n, 0, n - 1, seconds(0.5))
    backward = at["direction"] == "backward"
    t = np.arange(n) / FPS
    phase = 2 * np.pi * st["cadence"] * t * (-1.0 if backward else 1.0)
    _gait(curves, env, phase, st)
    curves.center["spine_flex"] += env * deg(st["lean"])
    if at["path"] != "straight":
        rate = deg(st["turn_rate"]) * (1.0 if at["path"] == "left" else -1.0)
        curves.yaw = np.cumsum(env * rate / FPS) - env[0] * rate / FPS
    if spec.family == "run":
        # Short flight phases between steps, twice per gait cycle, at the stride's speed.
        curves.lift = env * 0.05 * np.maximum(0.0, np.sin(2 * phase)) ** 2
        curves.velocity[:, 1] = env * 4 * LEG_LENGTH * np.sin(deg(st["hip_amp"])) * st["cadence"]
    return curves


def sample_jump(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    mode = str(rng.choice(["in_place", "forward"]))
    style = {
        "prep": rng.uniform(7, 10),
        "flight": rng.uniform(7, 10),
        "land": rng.uniform(7, 10),
        "gap": rng.uniform(3, 8),
        "crouch": rng.uniform(0.8, 1.0),
        "distance": rng.uniform(0.4, 0.9),
    }
    per_jump = style["prep"] + style["flight"] + style["land"] + style["gap"]
    reps = int(rng.integers(1, 4))
    while reps > 1 and reps * per_jump > hi:
        reps -= 1
    frames = fit_frames(rng, reps * per_jump + 4, lo, hi)
    style["pad"] = split_padding(rng, frames, int(reps * per_jump + 4))
    return ActionSpec("jump", frames, {"mode": mode, "reps": reps}, style)


def build_jump(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    crouch_keys, arm_keys = [(0.0, 0.0)], [(0.0, 0.0)]
    start = st["pad"] + 2.0
    g = 9.81
    for _ in range(spec.attrs["reps"]):
        take_off = start + st["prep"]
        landing = take_off + st["flight"]
        crouch_keys += [
            (start, 0.0),
            (take_off - 1, st["crouch"]),
            (take_off + 1, -0.3),
            (landing - 1, -0.2),
            (landing + 2, 0.7 * st["crouch"]),
            (landing + st["land"], 0.0),
        ]
        arm_keys += [
            (start, 0.0),
            (take_off - 1, -35.0),
            (take_off + 2, 140.0),
            (landing, 60.0),
            (landing + st["land"], 0.0),
        ]
        tf = st["flight"] / FPS
        u = (np.arange(n) - take_off) / st["flight"]
        air = (u > 0) & (u < 1)
        curves.lift += np.where(air, 0.5 * g * tf**2 * u * (1 - u), 0.0)
        if spec.attrs["mode"] == "forward":
            curves.velocity[:, 1] += np.where(air, st["distance"] / tf, 0.0)
        start = landing + st["land"] + st["gap"]
    crouch = keyframes(n, crouch_keys)
    arms = keyframes(n, arm_keys)
    bend = np.maximum(crouch, 0.0)
    point = np.maximum(-crouch, 0.0)  # legs straight and toes pointed in the air
    for k in (LEFT, RIGHT):
        s["hip_flex"][k] += deg(70) * bend
        s["knee"][k] += deg(110) * bend
        s["ankle"][k] += deg(70 - 110) * bend + deg(90) * point
        s["shoulder_flex"][k] += deg(arms)
    curves.center["spine_flex"] += deg(30) * bend
    return curves


def sample_sidestep(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    side = str(rng.choice(["left", "right"]))
    style = {"period": rng.uniform(14, 18), "abd": rng.uniform(14, 20), "lift": rng.uniform(0.6, 1.0)}
    steps = int(rng.integers(2, 6))
    while steps > 1 and steps * style["period"] + 6 > hi:
        steps -= 1
    active = steps * style["period"] + 6
    frames = fit_frames(rng, active, lo, hi)
    style["pad"] = split_padding(rng, frames, int(active))
    return ActionSpec("sidestep", frames, {"side": side, "steps": steps}, style)


def build_sidestep(spec: ActionSpec) -> PoseCurves:
    """Each step: the leading leg lifts and reaches out, lands, then carries the body over while
    the trailing foot lifts and follows (the planted-foot root motion does the travelling)."""
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    lead = side_index(spec.attrs["side"])
    p = st["period"]
    keys = [(0.0, 0.0)]
    for i in range(spec.attrs["steps"]):
        t0 = st["pad"] + 3 + i * p
        keys += [(t0, 0.0), (t0 + 0.4 * p, st["abd"]), (t0 + 0.5 * p, st["abd"]), (t0 + 0.95 * p, 0.0)]
        lift_leg(curves, lead, st["lift"] * bump(n, t0, 0.45 * p))
        lift_leg(curves, 1 - lead, st["lift"] * bump(n, t0 + 0.5 * p, 0.45 * p))
        frames = np.arange(n)
        curves.stance[(frames >= t0) & (frames < t0 + 0.5 * p)] = 1 - lead
        curves.stance[(frames >= t0 + 0.5 * p) & (frames < t0 + p)] = lead
    s["hip_abd"][lead] += deg(keyframes(n, keys))
    return curves


def sample_turn(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    side = str(rng.choice(["left", "right"]))
    angle = int(rng.choice([90, 180]))
    style = {"duration": rng.uniform(1.0, 1.6) * (1.0 if angle == 90 else 1.5), "step_amp": rng.uniform(0.5, 0.8)}
    active = seconds(style["duration"]) + 4
    frames = fit_frames(rng, active, lo, hi)
    style["pad"] = split_padding(rng, frames, int(active))
    return ActionSpec("turn", frames, {"side": side, "angle": angle}, style)


def build_turn(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    start = st["pad"] + 2
    end = start + seconds(st["duration"])
    sign = 1.0 if spec.attrs["side"] == "left" else -1.0
    curves.yaw = keyframes(n, [(start, 0.0), (end, sign * deg(spec.attrs["angle"]))])
    env = envelope(n, start, end, 3)
    steps = max(2, round(spec.attrs["angle"] / 45))
    phase = np.pi * steps * np.clip((np.arange(n) - start) / (end - start), 0, 1)
    # Feet lift in turn (left while phase is in its first half-cycle, right in the second).
    lifts = [np.maximum(0.0, np.sin(phase)) * env, np.maximum(0.0, -np.sin(phase)) * env]
    for k in (LEFT, RIGHT):
        lift_leg(curves, k, st["step_amp"] * lifts[k])
    curves.stance = np.where(env > 0.05, np.where(lifts[LEFT] > lifts[RIGHT], RIGHT, LEFT), np.nan).astype(np.float64)
    return curves


def sample_march(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    style = {"period": rng.uniform(22, 30), "hip": rng.uniform(60, 80), "knee": rng.uniform(80, 95)}
    steps = int(rng.integers(4, 11))
    while steps > 2 and steps * style["period"] / 2 + 6 > hi:
        steps -= 1
    active = steps * style["period"] / 2 + 6
    frames = fit_frames(rng, active, lo, hi)
    style["pad"] = split_padding(rng, frames, int(active))
    return ActionSpec("march", frames, {"steps": steps}, style)


def build_march(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    half = st["period"] / 2
    for i in range(spec.attrs["steps"]):
        k = i % 2
        b = bump(n, st["pad"] + 3 + i * half, half)
        s["hip_flex"][k] += deg(st["hip"]) * b
        s["knee"][k] += deg(st["knee"]) * b
        s["ankle"][k] += deg(st["hip"] - st["knee"]) * b
        curves.stance[b > 0] = 1 - k
        s["shoulder_flex"][1 - k] += deg(45) * b
        s["shoulder_flex"][k] -= deg(20) * b
    env = envelope(n, st["pad"], st["pad"] + spec.attrs["steps"] * half + 6, 4)
    for k in (LEFT, RIGHT):
        s["elbow"][k] += deg(80) * env
    return curves


def sample_jumping_jacks(rng: np.random.Generator, lo: int, hi: int) -> ActionSpec:
    style = {"period": rng.uniform(16, 22), "arm": rng.uniform(150, 170), "leg": rng.uniform(15, 22)}
    reps = int(rng.integers(2, 7))
    while reps > 1 and reps * style["period"] + 6 > hi:
        reps -= 1
    active = reps * style["period"] + 6
    frames = fit_frames(rng, active, lo, hi)
    style["pad"] = split_padding(rng, frames, int(active))
    return ActionSpec("jumping_jacks", frames, {"reps": reps}, style)


def build_jumping_jacks(spec: ActionSpec) -> PoseCurves:
    n, st = spec.frames, spec.style
    curves = PoseCurves(n)
    s = curves.side
    t0 = st["pad"] + 3
    open_ = np.zeros(n)
    for i in range(spec.attrs["reps"]):
        open_ += bump(n, t0 + i * st["period"], st["period"])
        # Two small hops per jack: out to the open stance and back together.
        for h in (0.0, 0.5):
            u = (np.arange(n) - (t0 + (i + h) * st["period"])) / (0.3 * st["period"])
            curves.lift += np.where((u > 0) & (u < 1), 0.12 * u * (1 - u), 0.0)
    for k in (LEFT, RIGHT):
        s["shoulder_abd"][k] += deg(st["arm"]) * open_
        s["hip_abd"][k] += deg(st["leg"]) * open_
        s["ankle"][k] += deg(25) * np.minimum(1.0, curves.lift / 0.02)
    return curves
