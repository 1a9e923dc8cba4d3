"""Registry of the action families and the composition of segments into one motion."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mgpt.data.procedural import actions_gestures as ges
from mgpt.data.procedural import actions_locomotion as loc
from mgpt.data.procedural.kinematics import CENTER_CHANNELS, FPS, SIDE_CHANNELS, PoseCurves
from mgpt.data.procedural.timeline import ActionSpec, deg


@dataclass(frozen=True)
class ActionFamily:
    name: str
    # (rng, min_frames, max_frames) -> spec of one segment of that many joint frames at most.
    sample: Callable[[np.random.Generator, int, int], ActionSpec]
    build: Callable[[ActionSpec], PoseCurves]
    # Whether the family has a left/right variant ("side" in its attrs).
    sided: bool = False


FAMILIES: dict[str, ActionFamily] = {
    f.name: f
    for f in (
        ActionFamily("walk", loc.sample_walk, loc.build_walk),
        ActionFamily("run", lambda r, lo, hi: loc.sample_walk(r, lo, hi, run=True), loc.build_walk),
        ActionFamily("jump", loc.sample_jump, loc.build_jump),
        ActionFamily("sidestep", loc.sample_sidestep, loc.build_sidestep, sided=True),
        ActionFamily("turn", loc.sample_turn, loc.build_turn, sided=True),
        ActionFamily("march", loc.sample_march, loc.build_march),
        ActionFamily("jumping_jacks", loc.sample_jumping_jacks, loc.build_jumping_jacks),
        ActionFamily("wave", ges.sample_wave, ges.build_wave, sided=True),
        ActionFamily("kick", ges.sample_kick, ges.build_kick, sided=True),
        ActionFamily("squat", ges.sample_squat, ges.build_squat),
        ActionFamily("punch", ges.sample_punch, ges.build_punch, sided=True),
        ActionFamily("clap", ges.sample_clap, ges.build_clap),
        ActionFamily("raise_arms", ges.sample_raise_arms, ges.build_raise_arms),
        ActionFamily("crouch", ges.sample_crouch, ges.build_crouch),
        ActionFamily("bow", ges.sample_bow, ges.build_bow),
        ActionFamily("balance", ges.sample_balance, ges.build_balance, sided=True),
    )
}
FAMILY_NAMES = tuple(FAMILIES)
# Families whose feet stay on the floor the whole time (no flight phase).
GROUND_BOUND = frozenset(FAMILY_NAMES) - {"jump", "run", "jumping_jacks"}


def sample_body_style(rng: np.random.Generator) -> dict[str, float]:
    """Per-motion idle details: how the arms hang and a slow sway, so neutral frames differ."""
    return {
        "arm_abd": rng.uniform(4, 12),
        "elbow": rng.uniform(5, 18),
        "knee": rng.uniform(0, 6),
        "sway_amp": rng.uniform(0.5, 2.5),
        "sway_hz": rng.uniform(0.15, 0.4),
        "sway_phase": rng.uniform(0, 2 * np.pi),
        "nod": rng.uniform(-5, 10),
    }


def compose(specs: list[ActionSpec], body: dict[str, float]) -> PoseCurves:
    """Pose curves of segments played one after another, heading carried across segments."""
    parts = [FAMILIES[s.family].build(s) for s in specs]
    n = sum(p.num_frames for p in parts)
    out = PoseCurves(n)
    cursor, heading = 0, 0.0
    for part in parts:
        sl = slice(cursor, cursor + part.num_frames)
        for name in CENTER_CHANNELS:
            out.center[name][sl] = part.center[name]
        for name in SIDE_CHANNELS:
            out.side[name][:, sl] = part.side[name]
        out.yaw[sl] = heading + part.yaw
        out.velocity[sl] = part.velocity
        out.lift[sl] = part.lift
        out.stance[sl] = part.stance
        heading = float(out.yaw[sl][-1])
        cursor += part.num_frames
    t = np.arange(n) / FPS
    sway = deg(body["sway_amp"]) * np.sin(2 * np.pi * body["sway_hz"] * t + body["sway_phase"])
    out.center["spine_side"] += sway
    out.center["head_nod"] += deg(body["nod"]) + 0.5 * sway
    for k in (0, 1):
        out.side["shoulder_abd"][k] += deg(body["arm_abd"])
        out.side["elbow"][k] += deg(body["elbow"])
        out.side["knee"][k] += deg(body["knee"])
    return out
