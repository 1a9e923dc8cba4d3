"""Skeleton animations of one or several motions side by side, as GIF (Pillow) or MP4 (ffmpeg).

Speed: one figure is built and fully drawn once; per frame only the moving artists are redrawn
over the saved background (blitting), so a 196-frame GIF of one motion takes about a second.
The output plays in real time at no more than MAX_OUTPUT_FPS frames per second: a faster motion
is subsampled with a larger frame stride.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from matplotlib.patches import Patch
from PIL import Image

from mgpt.motion.skeleton import Skeleton
from mgpt.render.inputs import GivenSpec, PreparedMotion, RenderError, prepare_motions
from mgpt.render.panel import RenderStyle, SkeletonPanel, new_figure, pixels, scene_bounds

MAX_OUTPUT_FPS = 20.0


def effective_stride(fps: float, stride: int) -> int:
    """The frame stride actually used: at least `stride`, and enough to stay at <= 20 fps."""
    if not (isinstance(stride, (int, np.integer)) and stride >= 1):
        raise RenderError(f"stride must be a positive integer, got {stride!r}")
    if not fps > 0:
        raise RenderError(f"fps must be positive, got {fps}")
    return max(int(stride), math.ceil(fps / MAX_OUTPUT_FPS - 1e-9))


def _legend(fig, style: RenderStyle, motions: list[PreparedMotion]) -> None:
    if not any(m.given.any() for m in motions):
        return
    handles = [Patch(color=style.given_color, label="given"), Patch(color=style.generated_color, label="generated")]
    fig.legend(handles=handles, loc="lower right", ncol=2, fontsize=7, frameon=False)


def animation_frames(
    motions: list[PreparedMotion], skel: Skeleton, style: RenderStyle, stride: int
) -> Iterator[np.ndarray]:
    """(H, W, 3) uint8 images of the side-by-side animation, one per `stride` source frames."""
    fig, canvas = new_figure(style.panel_width_in * len(motions), style.panel_height_in, style.dpi)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.85, wspace=0.0)
    bounds = scene_bounds(motions)
    panels = []
    for i, motion in enumerate(motions):
        ax = fig.add_subplot(1, len(motions), i + 1, projection="3d")
        panels.append(SkeletonPanel(ax, motion, skel, style, bounds))
    _legend(fig, style, motions)
    # Blitting: the static parts (floor, captions, legend) are drawn once; each frame restores
    # them and draws only the bones, grid, trajectory and clock on top.
    for panel in panels:
        panel.show(0)
        panel.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    length = max(m.num_frames for m in motions)
    for t in range(0, length, stride):
        canvas.restore_region(background)
        for panel in panels:
            panel.show(t)
            panel.draw_moving()
        yield pixels(canvas)


def _save_gif(frames: Iterator[np.ndarray], path: Path, frame_ms: float) -> int:
    # Each frame gets its own adaptive palette (128 colours are plenty for flat-shaded lines).
    images = [Image.fromarray(f).quantize(colors=128, method=Image.Quantize.FASTOCTREE) for f in frames]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=int(round(frame_ms)), loop=0, disposal=1, optimize=False
    )
    return len(images)


def _save_mp4(frames: Iterator[np.ndarray], path: Path, fps: float, ffmpeg: str) -> int:
    first = next(frames)
    h, w = first.shape[:2]
    pad_h, pad_w = h % 2, w % 2  # H.264 in yuv420p needs even sizes
    cmd = [
        ffmpeg,
        "-y",
        "-loglevel",
        "error",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb24",
        "-s",
        f"{w + pad_w}x{h + pad_h}",
        "-r",
        f"{fps:.6f}",
        "-i",
        "-",
        "-c:v",
        "libx264",
        "-pix_fmt",
        "yuv420p",
        "-movflags",
        "+faststart",
        str(path),
    ]
    # ffmpeg's messages go to a file, not a pipe: a full stderr pipe would block it mid-write.
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=log)
        count = 0
        try:
            for frame in _chain(first, frames):
                if pad_h or pad_w:
                    frame = np.pad(frame, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")
                proc.stdin.write(frame.tobytes())
                count += 1
            proc.stdin.close()
        except BrokenPipeError:
            pass  # ffmpeg stopped early; its exit status and message are reported below
        returncode = proc.wait()
        log.seek(0)
        message = log.read().decode(errors="replace").strip()
    if returncode != 0:
        raise RenderError(f"ffmpeg failed writing {path} (exit {returncode}): {message}")
    return count


def _chain(first: np.ndarray, rest: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
    yield first
    yield from rest


def render_video(
    motions: np.ndarray | Sequence[np.ndarray],
    path: str | Path,
    captions: Sequence[str | None] | None = None,
    given_masks: Sequence[GivenSpec] | None = None,
    fps: float | None = None,
    skeleton: str | Skeleton = "humanml3d",
    stride: int = 1,
    style: RenderStyle | None = None,
) -> int:
    """Animate joints (T, J, 3) of one motion or a list of motions side by side; returns the
    number of frames written. The suffix of `path` picks the format: .gif (always available) or
    .mp4 (needs ffmpeg on PATH). `fps` is the motions' frame rate (default: the skeleton's);
    `given_masks` marks per motion the frames that were given rather than generated, as a (T,)
    boolean mask or frame ranges [(start, end), ...]; they are drawn in `style.given_color`."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise RenderError(f"cannot render {path.name!r}: the file name must end in .gif or .mp4")
    ffmpeg = shutil.which("ffmpeg") if suffix == ".mp4" else None
    if suffix == ".mp4" and ffmpeg is None:
        raise RenderError(
            "MP4 output needs the ffmpeg program on PATH, which was not found; install "
            "ffmpeg (e.g. apt-get install ffmpeg) or write a .gif instead"
        )
    skel, prepared = prepare_motions(motions, skeleton, captions, given_masks)
    style = style or RenderStyle()
    source_fps = float(fps if fps is not None else skel.fps)
    step = effective_stride(source_fps, stride)
    if not path.parent.is_dir():
        raise RenderError(f"output folder {path.parent} does not exist")
    frames = animation_frames(prepared, skel, style, step)
    if suffix == ".gif":
        return _save_gif(frames, path, 1000.0 * step / source_fps)
    return _save_mp4(frames, path, source_fps / step, ffmpeg)


def render_gif(
    motions: np.ndarray | Sequence[np.ndarray],
    path: str | Path,
    captions: Sequence[str | None] | None = None,
    given_masks: Sequence[GivenSpec] | None = None,
    fps: float | None = None,
    skeleton: str | Skeleton = "humanml3d",
    stride: int = 1,
    style: RenderStyle | None = None,
) -> int:
    """`render_video` to a GIF file (the path must end in .gif)."""
    if Path(path).suffix.lower() != ".gif":
        raise RenderError(f"render_gif writes .gif files, got {Path(path).name!r}")
    return render_video(motions, path, captions, given_masks, fps, skeleton, stride, style)
