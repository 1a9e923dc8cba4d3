"""Skeleton animations (GIF/MP4) and film strips: frames, sizes, colours, errors."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from motion_synthetic import synthetic_clip
from PIL import Image

import mgpt.render.video as video
from mgpt.motion.skeleton import get_skeleton
from mgpt.render import RenderError, RenderStyle, render_filmstrip, render_gif, render_video

SMPL = get_skeleton("humanml3d")
STYLE = RenderStyle()
PANEL = (round(STYLE.panel_width_in * STYLE.dpi), round(STYLE.panel_height_in * STYLE.dpi))


def _clip(frames: int = 12, seed: int = 0) -> np.ndarray:
    return synthetic_clip(SMPL, frames=frames, seed=seed)


def _frames(path) -> list[np.ndarray]:
    with Image.open(path) as im:
        out = []
        for i in range(im.n_frames):
            im.seek(i)
            out.append(np.asarray(im.convert("RGB")).astype(int))
        return out


def _near(image: np.ndarray, color: str, tol: int = 12) -> np.ndarray:
    rgb = np.array(to_rgb(color)) * 255
    return (np.abs(image - rgb) <= tol).all(axis=-1)


# Hue tests that hold for every shade of the default colours (left limbs are drawn darker) and
# for nothing else in the picture (white, the beige floor and grid, grey text).
def _orange(image: np.ndarray) -> np.ndarray:
    return image[..., 0] - image[..., 2] > 60


def _blue_grey(image: np.ndarray) -> np.ndarray:
    return image[..., 2] - image[..., 0] > 15


def test_gif_frames_size_and_timing(tmp_path):
    path = tmp_path / "one.gif"
    assert render_gif(_clip(12), path, captions=["a person walks and turns"]) == 12
    with Image.open(path) as im:
        assert im.n_frames == 12 and im.size == PANEL
        assert im.info["duration"] == 50  # 20 fps
    frames = _frames(path)
    assert any((a != b).any() for a, b in zip(frames, frames[1:]))  # it moves


def test_skeleton_is_upright_and_the_floor_drawn(tmp_path):
    pose = np.zeros((22, 3))
    for j, p in enumerate(SMPL.parents):
        if p >= 0:
            pose[j] = pose[p] + SMPL.target_offsets[j]
    pose[:, 1] -= pose[:, 1].min()
    standing = np.repeat(pose[None], 3, axis=0)
    render_gif(standing, tmp_path / "stand.gif")
    frame = _frames(tmp_path / "stand.gif")[0]
    body = np.argwhere(_orange(frame))
    ys, xs = body[:, 0], body[:, 1]
    assert np.ptp(ys) > 2 * np.ptp(xs)  # taller than wide: Y is drawn up
    floor = np.argwhere(_near(frame, STYLE.floor_color, tol=6))
    assert len(floor) > 0.05 * frame.shape[0] * frame.shape[1]
    assert np.median(floor[:, 0]) > np.median(ys)  # the floor is below the body


def test_several_motions_side_by_side(tmp_path):
    path = tmp_path / "two.gif"
    written = render_gif([_clip(10), _clip(6, seed=1)], path, captions=["long one", None])
    with Image.open(path) as im:
        assert written == im.n_frames == 10  # the shorter motion holds its last pose
        assert im.size == (2 * PANEL[0], PANEL[1])


def test_given_frames_are_drawn_in_their_colour(tmp_path):
    clip = _clip(8)
    render_gif(clip, tmp_path / "plain.gif")
    render_gif(clip, tmp_path / "mask.gif", given_masks=[np.arange(8) < 4])
    render_gif(clip, tmp_path / "ranges.gif", given_masks=[[(0, 4)]])
    plain, mask, ranges = (_frames(tmp_path / f"{n}.gif") for n in ("plain", "mask", "ranges"))
    assert all(np.array_equal(a, b) for a, b in zip(mask, ranges))  # two ways to say the same
    # Given frames: blue-grey bones (orange only in the legend and the path still to come).
    assert all(_blue_grey(f).sum() > 4 * _orange(f).sum() for f in mask[:4])
    # Then orange bones; the given stretch of the path and the legend stay blue-grey.
    assert all(_orange(f).sum() > 4 * _blue_grey(f).sum() > 0 for f in mask[4:])
    assert all(_blue_grey(f).sum() < 5 for f in plain)  # no mask: nothing given, no legend
    assert (plain[0] != mask[0]).any()


def test_stride_and_output_fps_cap(tmp_path):
    clip = _clip(12)
    assert render_gif(clip, tmp_path / "s.gif", stride=3) == 4
    with Image.open(tmp_path / "s.gif") as im:
        assert im.n_frames == 4 and im.info["duration"] == 150  # still real time
    # A 60 fps motion plays at 20 fps: every third frame, 50 ms each.
    assert render_gif(clip, tmp_path / "f.gif", fps=60) == 4
    with Image.open(tmp_path / "f.gif") as im:
        assert im.info["duration"] == 50


def test_kit_skeleton_in_millimetres(tmp_path):
    kit = get_skeleton("kit")
    assert render_gif(synthetic_clip(kit, frames=4), tmp_path / "kit.gif", skeleton="kit") == 4


def test_real_clip(shared_data, tmp_path):
    base = shared_data / "humanml3d_mini"
    joints = np.load(base / "new_joints" / "000000.npy", allow_pickle=False)
    caption = (base / "texts" / "000000.txt").read_text().splitlines()[0].split("#")[0]
    assert render_gif(joints, tmp_path / "real.gif", captions=[caption], stride=8) == -(-len(joints) // 8)


def test_filmstrip_size_scales_with_frames_and_rows(tmp_path):
    one = render_filmstrip(_clip(10), tmp_path / "one.png", num_frames=3, captions=["walks"])
    two = render_filmstrip([_clip(10), _clip(5, 1)], tmp_path / "two.png", num_frames=6, given_masks=[[(0, 2)], None])
    with Image.open(one) as a, Image.open(two) as b:
        assert a.size == (round(3 * 1.5 * STYLE.dpi), round((1.9 + 0.35) * STYLE.dpi))
        assert b.size == (2 * a.size[0], 2 * a.size[1])
        strip = np.asarray(b.convert("RGB")).astype(int)
    # Key frame 0 of the first row is given (blue-grey); the second row has no given frames.
    half = strip.shape[0] // 2
    assert _blue_grey(strip[:half]).sum() > 50
    assert _blue_grey(strip[half:]).sum() < 5


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"motions": np.zeros((5, 21, 3))}, r"\(T, 22, 3\)"),
        ({"motions": np.zeros((5, 263))}, "features_to_joints"),
        ({"motions": np.full((5, 22, 3), np.nan)}, "NaN"),
        ({"motions": []}, "no motions"),
        ({"captions": ["a", "b"]}, "one entry per motion"),
        ({"captions": "a caption"}, "one entry per motion"),
        ({"given_masks": [np.ones(3, dtype=bool)]}, r"needs \(12,\)"),
        ({"given_masks": [[(5, 20)]]}, "outside its 12 frames"),
        ({"given_masks": [np.ones(12)]}, "boolean"),
        ({"skeleton": "horse"}, "unknown skeleton"),
        ({"stride": 0}, "stride"),
        ({"path": "clip.avi"}, ".gif or .mp4"),
    ],
)
def test_bad_input_errors(tmp_path, kwargs, message):
    args = {"motions": _clip(12), "path": "clip.gif", **kwargs}
    args["path"] = tmp_path / args["path"]
    with pytest.raises(RenderError, match=message):
        render_video(**args)
    assert not args["path"].exists()


def test_mp4_without_ffmpeg_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(video.shutil, "which", lambda name: None)
    with pytest.raises(RenderError, match="ffmpeg"):
        render_video(_clip(4), tmp_path / "a.mp4")
    with pytest.raises(RenderError, match=".gif"):
        render_gif(_clip(4), tmp_path / "a.mp4")
    with pytest.raises(RenderError, match=".png"):
        render_filmstrip(_clip(4), tmp_path / "a.gif")


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not on PATH")
def test_mp4_with_ffmpeg(tmp_path):
    path = tmp_path / "a.mp4"
    assert render_video([_clip(6), _clip(6, 1)], path) == 6
    assert path.stat().st_size > 1000


def _fake_ffmpeg(tmp_path, body: str) -> str:
    script = tmp_path / "ffmpeg"
    script.write_text("#!/bin/sh\n" + body + "\n")
    script.chmod(0o755)
    return str(script)


def test_mp4_frames_are_piped_to_ffmpeg(tmp_path, monkeypatch):
    # A stand-in that stores the raw RGB stream in the output file (the last argument).
    fake = _fake_ffmpeg(tmp_path, 'for last; do :; done\ncat > "$last"')
    monkeypatch.setattr(video.shutil, "which", lambda name: fake)
    path = tmp_path / "a.mp4"
    assert render_video(_clip(5), path) == 5
    assert path.stat().st_size == 5 * PANEL[0] * PANEL[1] * 3  # even sizes: no padding


def test_ffmpeg_failure_is_reported(tmp_path, monkeypatch):
    fake = _fake_ffmpeg(tmp_path, "echo 'codec missing' >&2\nexit 3")
    monkeypatch.setattr(video.shutil, "which", lambda name: fake)
    with pytest.raises(RenderError, match="exit 3.*codec missing"):
        render_video(_clip(5), tmp_path / "a.mp4")
