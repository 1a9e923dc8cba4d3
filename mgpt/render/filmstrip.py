"""A still "film strip": key frames of each motion in a row, one row per motion, as a PNG."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
from matplotlib.patches import Patch

from mgpt.motion.skeleton import Skeleton
from mgpt.render.inputs import GivenSpec, RenderError, prepare_motions
from mgpt.render.panel import RenderStyle, SkeletonPanel, new_figure, scene_bounds, wrap_caption


def key_frames(num_frames: int, count: int) -> np.ndarray:
    """`count` frame indices spread evenly from the first to the last frame (repeats when the
    motion has fewer frames than `count`)."""
    return np.rint(np.linspace(0, num_frames - 1, count)).astype(int)


def render_filmstrip(
    motions: np.ndarray | Sequence[np.ndarray],
    path: str | Path,
    num_frames: int = 8,
    captions: Sequence[str | None] | None = None,
    given_masks: Sequence[GivenSpec] | None = None,
    skeleton: str | Skeleton = "humanml3d",
    style: RenderStyle | None = None,
    cell_width_in: float = 1.5,
    cell_height_in: float = 1.9,
    caption_band_in: float = 0.35,
) -> Path:
    """Write a PNG of `num_frames` key frames per motion (one row each, caption above the row).

    The image is num_frames * cell_width_in wide and rows * (cell_height_in + caption_band_in)
    high, in inches at `style.dpi`. Frames given rather than generated are drawn in the given
    colour, as in the animations.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise RenderError(f"a film strip is a .png file, got {path.name!r}")
    if not (isinstance(num_frames, (int, np.integer)) and num_frames >= 1):
        raise RenderError(f"num_frames must be a positive integer, got {num_frames!r}")
    if not path.parent.is_dir():
        raise RenderError(f"output folder {path.parent} does not exist")
    skel, prepared = prepare_motions(motions, skeleton, captions, given_masks)
    style = style or RenderStyle()
    # Captions wrap to the whole row's width here, not one cell's.
    row_style = replace(style, title_chars=int(12 * cell_width_in * num_frames), title_lines=1)
    cell_style = replace(style, zoom=style.zoom * 1.4)  # small cells: let the floor reach the cell edges
    row_in = cell_height_in + caption_band_in
    width_in, height_in = num_frames * cell_width_in, len(prepared) * row_in
    fig, canvas = new_figure(width_in, height_in, style.dpi)
    bounds = scene_bounds(prepared)
    for row, motion in enumerate(prepared):
        top = 1.0 - row * row_in / height_in
        fig.text(
            0.01,
            top - 0.04 * caption_band_in / height_in,
            wrap_caption(motion.caption, row_style),
            ha="left",
            va="top",
            fontsize=8,
        )
        cell_bottom = top - row_in / height_in
        for col, t in enumerate(key_frames(motion.num_frames, num_frames)):
            rect = (col / num_frames, cell_bottom, 1.0 / num_frames, cell_height_in / height_in)
            ax = fig.add_axes(rect, projection="3d")
            SkeletonPanel(ax, motion, skel, cell_style, bounds, title="", frame_count=False).show(int(t))
    if any(m.given.any() for m in prepared):
        handles = [Patch(color=style.given_color, label="given"), Patch(color=style.generated_color, label="generated")]
        fig.legend(handles=handles, loc="upper right", ncol=2, fontsize=7, frameon=False)
    canvas.print_png(str(path))
    return path
