"""Pictures for people: skeleton animations (GIF, MP4) and film strips (PNG) of joint motions."""

from mgpt.render.filmstrip import key_frames, render_filmstrip
from mgpt.render.inputs import PreparedMotion, RenderError, prepare_motions
from mgpt.render.panel import RenderStyle
from mgpt.render.video import MAX_OUTPUT_FPS, render_gif, render_video

__all__ = [
    "MAX_OUTPUT_FPS",
    "PreparedMotion",
    "RenderError",
    "RenderStyle",
    "key_frames",
    "prepare_motions",
    "render_filmstrip",
    "render_gif",
    "render_video",
]
