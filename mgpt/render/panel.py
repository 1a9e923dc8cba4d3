"""One 3-D skeleton panel: floor, root trajectory, bones, caption; updated in place per frame.

Figures are built on matplotlib's Agg canvas directly (no pyplot, no display, no global state).
The camera follows the root: every frame is drawn with the root's floor position at the centre
of the panel, and the floor grid and trajectory slide underneath, so long walks stay readable.
World (x, y, z) with Y up is drawn at plot (x, -z, y): a proper rotation (no mirror image) that
puts the plot's vertical axis on Y.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

from mgpt.motion.skeleton import Skeleton
from mgpt.render.inputs import PreparedMotion


@dataclass
class RenderStyle:
    """Look of the renders. Colours are anything matplotlib accepts."""

    given_color: str = "#6f7f96"  # blue-grey: frames the model was given
    generated_color: str = "#ee7a1f"  # orange: frames the model generated
    floor_color: str = "#eceae4"
    grid_color: str = "#c9c5bb"
    trajectory_width: float = 1.5
    bone_width: float = 2.5
    panel_width_in: float = 3.2
    panel_height_in: float = 3.4
    dpi: int = 80
    elevation_deg: float = 18.0
    azimuth_deg: float = -60.0  # -90 looks straight at a body facing +Z
    zoom: float = 1.2  # mplot3d leaves wide margins around the box at zoom 1
    grid_step_m: float = 0.5
    title_chars: int = 38  # caption wrap width
    title_lines: int = 3  # longer captions are cut with an ellipsis
    left_shade: float = 0.72  # left limbs drawn darker than right ones, the spine in between
    spine_shade: float = 0.86


def _plot_coords(xyz: np.ndarray) -> np.ndarray:
    """World (..., 3) Y-up -> plot (..., 3) Z-up, without mirroring."""
    return np.stack([xyz[..., 0], -xyz[..., 2], xyz[..., 1]], axis=-1)


def wrap_caption(caption: str | None, style: RenderStyle) -> str:
    if not caption:
        return ""
    lines = textwrap.wrap(caption, style.title_chars)
    if len(lines) > style.title_lines:
        lines = lines[: style.title_lines]
        lines[-1] = lines[-1][: style.title_chars - 1].rstrip() + "\u2026"
    return "\n".join(lines)


def _shade(color: str, factor: float) -> tuple[float, float, float]:
    return tuple(float(c) * factor for c in to_rgb(color))


@dataclass
class SceneBounds:
    """Shared extent of every panel, so several motions are drawn at the same scale."""

    radius: float  # half-width of the floor square around the root, metres
    height: float  # top of the view, metres


def scene_bounds(motions: list[PreparedMotion]) -> SceneBounds:
    reach = 0.0
    top = 0.0
    for m in motions:
        around_root = m.joints[..., [0, 2]] - m.joints[:, :1, [0, 2]]
        reach = max(reach, float(np.abs(around_root).max()))
        top = max(top, float(m.joints[..., 1].max()))
    return SceneBounds(radius=max(1.0, reach + 0.3), height=max(1.9, top + 0.1))


class SkeletonPanel:
    """The artists of one motion on one 3-D axes; `show(t)` moves them to frame t."""

    def __init__(
        self,
        ax,
        motion: PreparedMotion,
        skel: Skeleton,
        style: RenderStyle,
        bounds: SceneBounds,
        title: str | None = None,
        title_gap: float = 0.13,
        frame_count: bool = True,
    ):
        self.motion = motion
        self.style = style
        self.bounds = bounds
        self._ax = ax
        R, H = bounds.radius, bounds.height
        ax.set_xlim(-R, R)
        ax.set_ylim(-R, R)
        ax.set_zlim(0.0, H)
        ax.set_box_aspect((2 * R, 2 * R, H), zoom=style.zoom)
        ax.view_init(elev=style.elevation_deg, azim=style.azimuth_deg)
        ax.set_axis_off()
        ax.set_facecolor("none")  # neighbouring panels may overlap a little; keep them visible
        ax.computed_zorder = False  # draw in the order below: floor, grid, path, bones
        floor = [[(-R, -R, 0.0), (R, -R, 0.0), (R, R, 0.0), (-R, R, 0.0)]]
        ax.add_collection3d(Poly3DCollection(floor, facecolors=style.floor_color, edgecolors="none", zorder=1))
        # Collections start with one zero-length segment: mplot3d cannot add an empty one.
        placeholder = [[(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]]
        self._grid = Line3DCollection(placeholder, colors=style.grid_color, linewidths=0.6, zorder=2)
        ax.add_collection3d(self._grid)
        self._trajectory = Line3DCollection(placeholder, linewidths=style.trajectory_width, zorder=3)
        ax.add_collection3d(self._trajectory)
        left = set(skel.left_joints)
        right = set(skel.right_joints)
        self._chains = [np.array(chain) for chain in skel.kinematic_chains]
        self._shades = []
        self._bones = []
        for chain in skel.kinematic_chains:
            tip = chain[-1]
            self._shades.append(style.left_shade if tip in left else 1.0 if tip in right else style.spine_shade)
            (line,) = ax.plot(
                [], [], [], lw=style.bone_width, solid_capstyle="round", marker="o", markersize=2.2, zorder=4
            )
            self._bones.append(line)
        self._colors = {
            flag: [_shade(style.given_color if flag else style.generated_color, s) for s in self._shades]
            for flag in (False, True)
        }
        self._segment_colors = np.array(
            [to_rgb(style.given_color if g else style.generated_color) for g in motion.given[:-1]]
        ).reshape(-1, 3)
        # The caption is a figure text above the axes: an axes title would make every draw
        # measure the hidden 3-D axis ticks to place it (a third of the frame time).
        box = ax.get_position()
        text = wrap_caption(motion.caption, style) if title is None else title
        ax.figure.text((box.x0 + box.x1) / 2, box.y1 + title_gap, text, ha="center", va="top", fontsize=8)
        self._clock = ax.text2D(0.03, 0.03, "", transform=ax.transAxes, fontsize=7, color="#555555")
        self._fps = skel.fps
        self._frame_count = frame_count

    def _grid_segments(self, root_xz: np.ndarray) -> np.ndarray:
        """Floor lines at world multiples of the grid step, seen from the root, inside the view."""
        R, step = self.bounds.radius, self.style.grid_step_m
        segments = []
        for axis in (0, 1):
            first = np.ceil((root_xz[axis] - R) / step)
            last = np.floor((root_xz[axis] + R) / step)
            for p in np.arange(first, last + 1) * step - root_xz[axis]:
                if axis == 0:  # world x runs along plot x
                    segments.append([(p, -R, 0.0), (p, R, 0.0)])
                else:  # world z runs along plot -y
                    segments.append([(-R, -p, 0.0), (R, -p, 0.0)])
        return np.array(segments)

    @property
    def _moving_artists(self) -> list:
        return [self._grid, self._trajectory, *self._bones, self._clock]

    def set_animated(self, animated: bool) -> None:
        """Animated artists are left out of full draws and drawn by `draw_moving` (blitting)."""
        for artist in self._moving_artists:
            artist.set_animated(animated)

    def draw_moving(self) -> None:
        """Draw only the moving artists over a restored background (the view must not change:
        it reuses the projection of the last full draw)."""
        for artist in self._moving_artists:
            if hasattr(artist, "do_3d_projection"):
                artist.do_3d_projection()
            self._ax.draw_artist(artist)

    def show(self, t: int) -> None:
        """Draw frame t (the last frame for t past the end, so shorter motions hold still)."""
        m = self.motion
        t = min(t, m.num_frames - 1)
        R = self.bounds.radius
        root_xz = m.joints[t, 0, [0, 2]]
        shift = np.array([root_xz[0], 0.0, root_xz[1]])
        pose = _plot_coords(m.joints[t] - shift)
        colors = self._colors[bool(m.given[t])]
        for line, chain, color in zip(self._bones, self._chains, colors):
            line.set_data_3d(pose[chain, 0], pose[chain, 1], pose[chain, 2])
            line.set_color(color)
        self._grid.set_segments(self._grid_segments(root_xz))
        path = m.joints[:, 0] - shift
        path[:, 1] = 0.0
        path = _plot_coords(path)
        if len(path) > 1:
            segments = np.stack([path[:-1], path[1:]], axis=1)
            inside = (np.abs(segments[..., :2]) <= R).all(axis=(1, 2))
            self._trajectory.set_segments(segments[inside])
            self._trajectory.set_color(self._segment_colors[inside])
        count = f"  ({t + 1}/{m.num_frames})" if self._frame_count else ""
        self._clock.set_text(f"{t / self._fps:.2f} s{count}")


def new_figure(width_in: float, height_in: float, dpi: int) -> tuple[Figure, FigureCanvasAgg]:
    fig = Figure(figsize=(width_in, height_in), dpi=dpi, facecolor="white")
    return fig, FigureCanvasAgg(fig)


def pixels(canvas: FigureCanvasAgg) -> np.ndarray:
    """The canvas as drawn so far, (H, W, 3) uint8."""
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
