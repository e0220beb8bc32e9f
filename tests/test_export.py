"""The output side: every pass is read back by a real client (ffmpeg, OpenEXR, OpenCV), not by our own code.

One small shot (160x120, 0.6 s at 10 fps = 6 frames, a basketball thrown across
the view so every frame sees it) is composed once per module; each test writes
it with the export settings it needs. Shadows come from a synthetic matte
under the ball, so these tests do not depend on the renderer's shadow pass.
"""
from __future__ import annotations

import json
import re
import subprocess
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

import bouncecomp.export as export
from bouncecomp import ShotConfig, compose, write_shot
from bouncecomp.config import DepthSettings, ExportSettings, PhysicsSettings, Throw, load_ball
from bouncecomp.errors import ShotError
from bouncecomp.render import BallCrop, ShadowCrop, decode_srgb8, linear_to_srgb
from bouncecomp.render.composite import Window
from bouncecomp.render.strobe import strobe_image, strobe_indices, warm_to_cool

from conftest import room_photo

W, H, N, START = 160, 120, 6, 1001
STEM = "room"


# ---------------------------------------------------------------------------
# Fixtures
# ---------------------------------------------------------------------------
def _synthetic_shadows(shot) -> list[ShadowCrop]:
    """Per frame, a soft elliptical shadow (darkest 0.4) just below the ball's image."""
    track = shot.track()
    out = []
    for (u, v), r in zip(track["uv"], track["radius_px"]):
        x0, y0 = int(u) - 12, int(v + r) + 1
        yy, xx = np.mgrid[0:10, 0:25].astype(np.float32)
        d2 = ((xx - 12) / 10) ** 2 + ((yy - 4) / 4) ** 2
        matte = (1.0 - 0.6 * np.exp(-2.0 * d2)).astype(np.float32)
        # keep the crop inside the photo, as the renderer's crops are
        xa, ya, xb, yb = max(x0, 0), max(y0, 0), min(x0 + 25, W), min(y0 + 10, H)
        if xb <= xa or yb <= ya:
            out.append(ShadowCrop.empty())
        else:
            out.append(ShadowCrop(matte[ya - y0:yb - y0, xa - x0:xb - x0], xa, ya))
    return out


@pytest.fixture(scope="module")
def base_shot(tmp_path_factory):
    photo = room_photo(tmp_path_factory.mktemp("photo") / f"{STEM}.png")
    # The prior depth backend keeps the throw's path independent of the shipped network.
    cfg = ShotConfig(ball=load_ball("basketball"), physics=PhysicsSettings(duration=0.6),
                     depth=DepthSettings(backend="prior"),
                     throw=Throw(start_uv=(35, 30), start_depth=2.0, direction=(1.0, -0.8, 0.0), speed=2.5),
                     export=ExportSettings(fps=10))
    shot = compose(photo, cfg)
    assert len(shot.ball) == N and all(shot.coverage(i) > 0.99 for i in range(N))
    shot.shadow = _synthetic_shadows(shot)
    return shot


def _with(shot, **export_settings):
    """The same shot with other export settings (the rendered crops are shared, not copied)."""
    return replace(shot, config=replace(shot.config, export=replace(shot.config.export, **export_settings)))


@pytest.fixture(scope="module")
def full(base_shot, tmp_path_factory):
    """Every pass, numbered from 1001."""
    shot = _with(base_shot, start_frame=START, exr=True, prores=True)
    return shot, write_shot(shot, tmp_path_factory.mktemp("full"))


# ---------------------------------------------------------------------------
# Real clients
# ---------------------------------------------------------------------------
def _ffmpeg(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([export.ffmpeg_exe(), "-hide_banner", "-nostdin", *args],
                          capture_output=True, text=True, timeout=60)


def _video_stream(*input_args: str) -> str:
    """The 'Stream #0:0 ... Video: ...' line ffmpeg prints for an input (ffmpeg exits 1: no output given)."""
    line = re.search(r"Stream #0:0.*?Video: (.*)", _ffmpeg(*input_args).stderr)
    assert line, f"no video stream in {input_args}"
    return line.group(1)


def _count_frames(*input_args: str) -> int:
    """Frames ffmpeg decodes from an input, by decoding all of them to the null muxer."""
    r = _ffmpeg(*input_args, "-map", "0:v:0", "-f", "null", "-")
    assert r.returncode == 0, r.stderr
    return int(re.findall(r"frame=\s*(\d+)", r.stderr)[-1])


def _decode(path: Path, pix_fmt: str, dtype, channels: int, size=(W, H)) -> np.ndarray:
    """Every frame of a video as (T, h, w, channels), decoded by ffmpeg."""
    r = subprocess.run([export.ffmpeg_exe(), "-v", "error", "-i", str(path), "-f", "rawvideo",
                        "-pix_fmt", pix_fmt, "-"], capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return np.frombuffer(r.stdout, dtype).reshape(-1, size[1], size[0], channels)


def _read(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img


# ---------------------------------------------------------------------------
# Layout and manifest
# ---------------------------------------------------------------------------
def test_layout_keeps_the_stem_and_numbers_from_start_frame(full):
    _, d = full
    assert d.name == STEM
    names = {p.relative_to(d).as_posix() for p in d.rglob("*")}
    for sub, suffix, ext in (("comp", "", "png"), ("ball", "_ball", "png"), ("shadow", "_shadow", "png"),
                             ("exr", "", "exr")):
        frames = sorted(p.name for p in (d / sub).iterdir())
        assert frames == [f"{STEM}{suffix}.{START + i:04d}.{ext}" for i in range(N)]
    for f in (f"{STEM}.mp4", f"{STEM}_ball.mov", f"{STEM}_shadow.mov", f"{STEM}_preview.gif",
              f"{STEM}_strobe.png", "trajectory.json", "shot.toml"):
        assert f in names
    assert not [n for n in names if Path(n).name.startswith(".")]  # no scratch files (GIF frames, palette)
    assert not [p for p in d.parent.iterdir() if p.name != STEM]   # no temporary folder beside it


def test_trajectory_json_lists_every_pass_and_each_exists(full):
    _, d = full
    outputs = json.loads((d / "trajectory.json").read_text())["outputs"]
    listed = set()
    for o in outputs:
        if "pattern" in o:
            assert (o["first_frame"], o["last_frame"], o["frame_count"]) == (START, START + N - 1, N)
            for k in range(o["first_frame"], o["last_frame"] + 1):
                assert (d / (o["pattern"] % k)).is_file(), o["pattern"] % k
            listed.add(o["pattern"])
        else:
            assert (d / o["path"]).is_file(), o["path"]
            listed.add(o["path"])
    assert {f"comp/{STEM}.%04d.png", f"ball/{STEM}_ball.%04d.png", f"shadow/{STEM}_shadow.%04d.png",
            f"exr/{STEM}.%04d.exr", f"{STEM}.mp4", f"{STEM}_ball.mov", f"{STEM}_shadow.mov",
            f"{STEM}_preview.gif", f"{STEM}_strobe.png", "trajectory.json", "shot.toml"} <= listed
    exr = next(o for o in outputs if o["pass"] == "exr")
    assert exr["alpha"] == "premultiplied" and exr["channels"]["depth.Z"] == "float"


def test_only_the_asked_passes_are_written(base_shot, tmp_path):
    shot = _with(base_shot, video=False, gif=False, strobe=False)
    d = write_shot(shot, tmp_path)
    top = sorted(p.name for p in d.iterdir())
    assert top == ["ball", "comp", "shadow", "shot.toml", "trajectory.json"]


# ---------------------------------------------------------------------------
# Videos, read by ffmpeg
# ---------------------------------------------------------------------------
def test_mp4_is_h264_yuv420p_bt709_with_every_frame(full):
    _, d = full
    mp4 = d / f"{STEM}.mp4"
    stream = _video_stream("-i", str(mp4))
    assert stream.startswith("h264") and "yuv420p" in stream and "bt709" in stream
    assert _count_frames("-i", str(mp4)) == N
    # Decoded with the matrix it is tagged with, it shows the composite PNGs: no colour
    # shift on the wall or the floor (a BT.601/709 mix-up shifts the floor's red by ~4).
    frames = _decode(mp4, "rgb24", np.uint8, 3).astype(float)
    comp = np.stack([_read(d / "comp" / f"{STEM}.{START + i:04d}.png") for i in range(N)]).astype(float)
    for region in (np.s_[:, :50], np.s_[:, 75:]):
        assert np.abs((frames[region] - comp[region]).mean(axis=(0, 1, 2))).max() < 2.5


def test_prores_ball_is_4444_with_alpha_and_matches_the_ball_pass(full):
    _, d = full
    mov = d / f"{STEM}_ball.mov"
    stream = _video_stream("-i", str(mov))
    assert re.match(r"prores \(4444\)", stream), stream
    assert re.search(r"yuva444p\d*le", stream), stream  # 4:4:4 with an alpha plane
    assert _count_frames("-i", str(mov)) == N
    frames = _decode(mov, "rgba64le", "<u2", 4).astype(np.float64) / 65535
    png = np.stack([_read(d / "ball" / f"{STEM}_ball.{START + i:04d}.png") for i in range(N)]) / 255.0
    assert np.abs(frames[..., 3] - png[..., 3]).max() < 2 / 255  # alpha is coded losslessly-ish
    solid = png[..., 3] > 0.99
    assert solid.sum() > 100
    assert np.abs(frames[..., :3][solid] - png[..., :3][solid]).mean() < 0.01


def test_prores_shadow_is_the_matte(full):
    _, d = full
    mov = d / f"{STEM}_shadow.mov"
    stream = _video_stream("-i", str(mov))
    assert stream.startswith("prores") and "yuv444p" in stream
    assert _count_frames("-i", str(mov)) == N
    gray = _decode(mov, "gray16le", "<u2", 1)[..., 0].astype(np.float64) / 65535
    png = np.stack([_read(d / "shadow" / f"{STEM}_shadow.{START + i:04d}.png") for i in range(N)]) / 255.0
    assert np.abs(gray - png).max() < 0.02
    assert gray.min() < 0.9 and np.median(gray) > 0.99  # a shadow somewhere, white elsewhere


def test_png_sequences_read_by_pattern_with_ffmpeg_image2(full):
    _, d = full
    for pattern in (f"comp/{STEM}.%04d.png", f"ball/{STEM}_ball.%04d.png", f"shadow/{STEM}_shadow.%04d.png"):
        args = ("-f", "image2", "-start_number", str(START), "-i", str(d / pattern))
        assert _count_frames(*args) == N, pattern
    assert "rgba" in _video_stream("-f", "image2", "-start_number", str(START), "-i",
                                   str(d / f"ball/{STEM}_ball.%04d.png"))
    assert "gray" in _video_stream("-f", "image2", "-start_number", str(START), "-i",
                                   str(d / f"shadow/{STEM}_shadow.%04d.png"))


def test_preview_gif_is_small_and_plays_the_shot(full):
    _, d = full
    gif = d / f"{STEM}_preview.gif"
    stream = _video_stream("-i", str(gif))
    assert stream.startswith("gif")
    w, h = map(int, re.search(r"(\d+)x(\d+)", stream).groups())
    assert (w, h) == (W, H)  # already under 480 px: never upscaled
    assert _count_frames("-i", str(gif)) == N  # 10 fps is under the 12 fps cap: every frame


def test_preview_gif_of_a_big_fast_shot_is_downscaled_and_decimated(tmp_path):
    from bouncecomp.export import PreviewGif

    rng = np.random.default_rng(3)
    gif = PreviewGif(tmp_path / "p.gif", 1280, 720, 30.0)
    assert gif.size == (480, 270) and gif.step == 3 and gif.fps == 10.0
    for i in range(9):
        gif.send(i, rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8))
    gif.close()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert "480x270" in _video_stream("-i", str(tmp_path / "p.gif"))
    assert _count_frames("-i", str(tmp_path / "p.gif")) == 3


@pytest.mark.parametrize("width,height", [(1280, 720), (1920, 1080), (1000, 750), (721, 405), (1279, 719),
                                          (800, 1200), (320, 180)])
def test_the_preview_gif_downscales_only_the_rows_a_frame_was_drawn_in(tmp_path, width, height):
    """Told the rows outside which a frame is the plate, PreviewGif downscales a slab around them and
    takes the rest from the downscaled plate: every kept frame must be the bytes INTER_AREA gives for the
    whole frame (sizes whose ratio reduces to small slabs, a prime height, a portrait, and no downscale)."""
    import cv2

    from bouncecomp.export import PreviewGif

    rng = np.random.default_rng(width + height)
    plate = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    gif = PreviewGif(tmp_path / "p.gif", width, height, 10.0, background=plate)
    expected = []
    for i, (a, b) in enumerate([(0, 0), (0, 1), (height - 1, height), (height // 3, height // 3 + 37),
                                (5, height), (0, height)]):
        f = plate.copy()
        f[a:b] = rng.integers(0, 256, (b - a, width, 3), dtype=np.uint8)
        gif.send(i, f, (a, b))
        expected.append(f if gif.size == (width, height) else cv2.resize(f, gif.size, interpolation=cv2.INTER_AREA))
    gif._drain()
    assert gif._raw_path.read_bytes() == b"".join(e.tobytes() for e in expected)
    gif.abort()


def test_the_preview_gif_is_the_bytes_of_a_palette_made_in_a_run_of_its_own(tmp_path):
    """PreviewGif makes its palette and maps the frames onto it in one ffmpeg run; it must give the
    file that two runs (palette first, then paletteuse) give."""
    import subprocess

    import cv2
    from imageio_ffmpeg import get_ffmpeg_exe

    from bouncecomp.export import PreviewGif

    plate = np.tile(np.linspace(20, 230, 160, dtype=np.uint8)[None, :, None], (90, 1, 3))
    frames = []
    for k in range(6):
        f = plate.copy()
        cv2.circle(f, (20 + 20 * k, 30 + 6 * k), 9, (200, 230, 40), -1)
        frames.append(f)
    gif = PreviewGif(tmp_path / "one.gif", 160, 90, 10.0)
    for i, f in enumerate(frames):
        gif.send(i, f)
    gif.close()
    (tmp_path / "raw.rgb").write_bytes(b"".join(f.tobytes() for f in frames))
    src = ["-f", "rawvideo", "-pix_fmt", "rgb24", "-s", "160x90", "-framerate", "10", "-i", str(tmp_path / "raw.rgb")]
    ff = [get_ffmpeg_exe(), "-hide_banner", "-nostdin", "-loglevel", "error", "-y"]
    subprocess.run([*ff, *src, "-vf", "palettegen=stats_mode=full", "-update", "1", "-frames:v", "1",
                    str(tmp_path / "palette.png")], check=True)
    subprocess.run([*ff, *src, "-i", str(tmp_path / "palette.png"), "-lavfi",
                    "[0:v][1:v]paletteuse=dither=sierra2_4a:diff_mode=rectangle", "-loop", "0",
                    str(tmp_path / "two.gif")], check=True)
    assert (tmp_path / "one.gif").read_bytes() == (tmp_path / "two.gif").read_bytes()


def test_odd_sized_frames_encode(tmp_path):
    """A 161x121 photo: H.264 4:2:0 needs even sizes (padded by a pixel), ProRes 4444 takes it as is."""
    w, h = 161, 121
    rgb = np.full((h, w, 3), 90, np.uint8)
    rgba = np.zeros((h, w, 4), np.uint16)
    rgba[40:80, 50:90] = (60000, 30000, 1000, 65535)
    mp4 = export.h264_writer(tmp_path / "o.mp4", w, h, 24.0)
    mov = export.prores_writer(tmp_path / "o.mov", w, h, 24.0, alpha=True)
    for _ in range(3):
        mp4.send(rgb)
        mov.send(rgba)
    mp4.close()
    mov.close()
    assert "162x122" in _video_stream("-i", str(tmp_path / "o.mp4"))
    assert "161x121" in _video_stream("-i", str(tmp_path / "o.mov"))
    back = _decode(tmp_path / "o.mov", "rgba64le", "<u2", 4, size=(w, h))
    assert back.shape[0] == 3 and np.abs(back[0, 60, 70].astype(int) - rgba[60, 70]).max() < 300


# ---------------------------------------------------------------------------
# EXR, read by OpenEXR
# ---------------------------------------------------------------------------
def test_exr_has_every_layer_with_the_right_values(full):
    import OpenEXR

    shot, d = full
    k = 3
    f = OpenEXR.File(str(d / "exr" / f"{STEM}.{START + k:04d}.exr"), separate_channels=True)
    ch = {name: c.pixels for name, c in f.channels().items()}
    assert set(ch) == {"ball.R", "ball.G", "ball.B", "ball.A", "shadow.Y", "depth.Z"}
    for name in ("ball.R", "ball.G", "ball.B", "ball.A", "shadow.Y"):
        assert ch[name].dtype == np.float16 and ch[name].shape == (H, W), name
    assert ch["depth.Z"].dtype == np.float32
    assert f.header()["compression"] == OpenEXR.ZIP_COMPRESSION

    ball = shot.ball[k].paste(W, H)
    a = ch["ball.A"].astype(np.float32)
    assert np.abs(a - ball.rgba[..., 3]).max() < 2e-3
    opaque = a > 0.999
    assert opaque.sum() > 50
    # depth of the ball's near surface: within a radius of its centre's depth
    z_centre, r = shot.frames.position[k, 2], shot.config.ball.radius
    z = ch["depth.Z"][opaque]
    assert (z > z_centre - r - 1e-3).all() and (z < z_centre + 1e-3).all()
    assert np.allclose(ch["depth.Z"], ball.depth, atol=1e-5)
    assert (ch["depth.Z"][a == 0] == 0).all()
    # premultiplied linear colour
    rgb = np.stack([ch[f"ball.{c}"].astype(np.float32) for c in "RGB"], -1)
    assert np.allclose(rgb, ball.rgba[..., :3] * ball.rgba[..., 3:], atol=2e-3)
    assert (rgb[a == 0] == 0).all()
    # the shadow, linear (no sRGB curve in an EXR)
    assert np.allclose(ch["shadow.Y"], shot.shadow[k].paste(W, H), atol=1e-3)


# ---------------------------------------------------------------------------
# PNG passes, read by OpenCV
# ---------------------------------------------------------------------------
def test_default_passes_are_8_bit_and_the_matte_is_one_channel(full):
    shot, d = full
    ball = _read(d / "ball" / f"{STEM}_ball.{START:04d}.png")
    matte = _read(d / "shadow" / f"{STEM}_shadow.{START:04d}.png")
    assert ball.dtype == np.uint8 and ball.shape == (H, W, 4)
    assert matte.dtype == np.uint8 and matte.shape == (H, W)
    # the matte is stored sRGB-encoded, so an sRGB-reading editor's multiply matches the linear composite
    expect = np.round(linear_to_srgb(shot.shadow[0].paste(W, H)) * 255)
    assert np.abs(matte.astype(int) - expect).max() <= 1
    assert matte.min() < 200 and (matte == 255).mean() > 0.8


def test_16_bit_ball_and_shadow_passes(base_shot, tmp_path):
    shot = _with(base_shot, bit_depth=16, video=False, gif=False, strobe=False, prores=True)
    d = write_shot(shot, tmp_path)
    ball = _read(d / "ball" / f"{STEM}_ball.0001.png")
    matte = _read(d / "shadow" / f"{STEM}_shadow.0001.png")
    assert ball.dtype == np.uint16 and ball.shape == (H, W, 4)
    assert matte.dtype == np.uint16 and matte.ndim == 2
    # finer than 8 bit: some codes are not multiples of 257
    edge = (ball[..., 3] > 0) & (ball[..., 3] < 65535)
    assert edge.any() and (ball[..., 3][edge] % 257 != 0).any()
    # and the colour is the 8-bit pass's, more finely
    eight = export.ball_srgb(shot.ball[0], W, H, 8)
    assert np.abs(ball.astype(float) / 65535 - eight.astype(float) / 255).max() < 1 / 255
    assert eight.dtype == np.uint8
    assert _count_frames("-i", str(d / f"{STEM}_ball.mov")) == N


def test_without_shadows_the_matte_is_white(base_shot, tmp_path):
    shot = replace(_with(base_shot, exr=True, video=False, gif=False), shadow=[])
    d = write_shot(shot, tmp_path)
    for i in range(N):
        assert (_read(d / "shadow" / f"{STEM}_shadow.{i + 1:04d}.png") == 255).all()
    import OpenEXR
    f = OpenEXR.File(str(d / "exr" / f"{STEM}.0001.exr"), separate_channels=True)
    assert (f.channels()["shadow.Y"].pixels == 1).all()
    assert (d / f"{STEM}_strobe.png").is_file()


# ---------------------------------------------------------------------------
# Strobe
# ---------------------------------------------------------------------------
def _warmth(rgb: np.ndarray) -> float:
    """Mean red minus blue of (n, 3) pixels: > 0 warm, < 0 cool."""
    rgb = rgb.astype(np.float64)
    return float((rgb[:, 0] - rgb[:, 2]).mean())


def test_strobe_shows_the_ball_in_separate_places(base_shot, tmp_path):
    d = write_shot(_with(base_shot, strobe_every=2, video=False, frames=False, gif=False), tmp_path)
    strobe = _read(d / f"{STEM}_strobe.png")
    plate = base_shot.photo.rgb
    assert strobe.shape == plate.shape and strobe.dtype == np.uint8
    changed = (np.abs(strobe.astype(int) - plate.astype(int)).max(-1) > 40).astype(np.uint8)
    # the thin path line joining the copies is eroded away; the copies themselves are 16 px wide
    changed = cv2.erode(changed, np.ones((3, 3), np.uint8), iterations=2)
    n_places, _ = cv2.connectedComponents(changed)
    assert n_places - 1 == 3  # frames 1, 3, 5 (the label count includes the background)


def test_strobe_is_warm_early_and_cool_late(full):
    shot, d = full
    strobe = _read(d / f"{STEM}_strobe.png")
    shown = json.loads((d / "trajectory.json").read_text())["outputs"]
    shown = next(o for o in shown if o["pass"] == "strobe")["frames"]
    idx = [f - START for f in shown]
    assert len(idx) >= 5 and idx[0] == 0
    alphas = [shot.ball[i].paste(W, H).rgba[..., 3] for i in idx]
    warmth = []
    for j, a in enumerate(alphas):
        others = np.max([b for m, b in enumerate(alphas) if m != j], axis=0)
        own = (a > 0.9) & (others == 0)  # pixels only this copy covers
        assert own.sum() > 5
        warmth.append(_warmth(strobe[own]))
    assert warmth[0] > 40 and warmth[-1] < -40
    assert warmth[0] > warmth[len(warmth) // 2] > warmth[-1]


def test_strobe_every_sets_the_step(base_shot, tmp_path):
    d = write_shot(_with(base_shot, strobe_every=3, video=False, frames=False, gif=False), tmp_path)
    outputs = json.loads((d / "trajectory.json").read_text())["outputs"]
    assert next(o for o in outputs if o["pass"] == "strobe")["frames"] == [1, 4]


def _disc(x0: int, y0: int, size: int, color=(0.8, 0.8, 0.8)) -> BallCrop:
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    c = size / 2
    a = np.clip(c - np.hypot(xx - c, yy - c), 0, 1).astype(np.float32)
    shade = np.clip(1.2 - (yy / size), 0.2, 1.0)[..., None]  # lit from above
    rgba = np.concatenate([np.asarray(color, np.float32) * shade, a[..., None]], -1).astype(np.float32)
    return BallCrop(rgba * (a[..., None] > 0), np.where(a > 0, 2.0, 0.0).astype(np.float32), x0, y0)


def test_strobe_image_on_synthetic_crops():
    plate = np.full((60, 200, 3), 128, np.uint8)
    balls = [_disc(10 + 30 * i, 20, 16) for i in range(6)] + [BallCrop.empty()]
    shadows = [ShadowCrop(np.full((4, 16), 0.2, np.float32), 10 + 30 * i, 40) for i in range(6)]
    img, shown = strobe_image(plate, balls, shadows, every=1)
    assert shown.tolist() == [0, 1, 2, 3, 4, 5]  # the empty last frame is not shown
    centres = np.stack([img[28, 18 + 30 * i] for i in range(6)])
    warmth = centres[:, 0].astype(int) - centres[:, 2]
    assert warmth[0] > 80 and warmth[-1] < -80
    hue = cv2.cvtColor(centres[None], cv2.COLOR_RGB2HSV_FULL)[0, :, 0]  # 0 red, 85 green, 170 blue
    assert (np.diff(hue.astype(int)) > 0).all(), hue  # red -> orange -> ... -> blue, in order
    # shading kept: the top of each copy is brighter than its bottom
    assert img[22, 18].sum() > img[34, 18].sum()
    # each copy's shadow is laid down faintly: darker than the plate, lighter than the matte itself
    s = img[41, 18].astype(int)
    lin = decode_srgb8(np.uint8(128))
    assert (s < 128).all() and (s > round(float(linear_to_srgb(lin * 0.2)) * 255)).all()
    # far-to-near order: a nearer copy covers a farther one where they overlap
    a, b = _disc(10, 10, 20), _disc(20, 10, 20)
    img2, _ = strobe_image(np.full((40, 50, 3), 128, np.uint8), [a, b], distance=np.array([1.0, 3.0]), every=1)
    assert int(img2[20, 27, 0]) - int(img2[20, 27, 2]) > 0  # the overlap shows the first (warm, nearer) copy


def _path_on_whole_frame(canvas, uv, seen, first, last):
    """The strobe's path drawn as the docstring of ``_draw_path`` says, on the whole frame: the reference."""
    from bouncecomp.render.strobe import _PATH_OPACITY

    H, W = canvas.shape[:2]
    overlay, thickness, span = canvas.copy(), max(1, round(min(H, W) / 360)), max(last - first, 1)
    for i in range(first, last):
        if seen[i] and seen[i + 1] and np.isfinite(uv[i:i + 2]).all():
            p0, p1 = (tuple(int(round(c * 16)) for c in uv[j]) for j in (i, i + 1))
            color = tuple(float(c) for c in 255.0 * warm_to_cool((i + 0.5 - first) / span))
            cv2.line(overlay, p0, p1, color, thickness, cv2.LINE_AA, shift=4)
    changed = (overlay != canvas).any(axis=-1, keepdims=True)
    mixed = canvas * (1.0 - _PATH_OPACITY) + overlay * _PATH_OPACITY
    canvas[...] = np.where(changed, np.round(mixed), canvas).astype(np.uint8)


@pytest.mark.parametrize("width,height", [(50, 40), (640, 480), (1280, 720), (3840, 2160)])
def test_strobe_path_drawn_in_its_box_is_the_whole_frames(width, height):
    """The path is drawn and mixed inside its bounding box only; the pixels are those of drawing it on the
    whole frame, for paths that cross the frame's edges, leave it, skip unseen frames or hold NaN."""
    from bouncecomp.render.strobe import _draw_path

    rng = np.random.default_rng(width)
    drawn = 0
    for case in range(12 if width < 3000 else 3):
        T = int(rng.integers(3, 30))
        uv = rng.uniform([-20, -20], [width + 20, height + 20]) + np.cumsum(
            rng.normal(0, [3, 30, 200][case % 3], (T, 2)), axis=0)
        if case % 4 == 0:  # along the left or right edge, in and out of the frame
            uv[:, 0] = [0.2, width - 0.7, -3.0, width + 2.0][case % 3] + rng.normal(0, 2, T)
        if case % 5 == 1:
            uv[int(rng.integers(T))] = np.nan
        seen = rng.random(T) > 0.15
        first, last = sorted(int(k) for k in rng.integers(0, T, 2))
        canvas = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        expected, got = canvas.copy(), canvas.copy()
        _path_on_whole_frame(expected, uv, seen, first, last)
        _draw_path(got, uv, seen, first, last)
        np.testing.assert_array_equal(got, expected)
        drawn += not np.array_equal(got, canvas)
    assert drawn >= 2  # the cases draw something


def test_strobe_indices_and_ramp():
    cov = np.r_[np.zeros(5), np.ones(100), np.zeros(5)]
    idx = strobe_indices(cov)
    assert idx[0] == 5 and 10 <= len(idx) <= 13 and idx[-1] <= 104
    assert strobe_indices(cov, every=50).tolist() == [5, 55]
    assert strobe_indices(np.zeros(4)).size == 0
    ends = warm_to_cool([0.0, 1.0])
    assert ends[0, 0] > ends[0, 2] and ends[1, 2] > ends[1, 0]


# ---------------------------------------------------------------------------
# Atomicity
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("writer", ["PngSequence.write", "write_exr"])
def test_a_failure_midway_leaves_nothing_and_keeps_the_old_output(base_shot, tmp_path, monkeypatch, writer):
    shot = _with(base_shot, exr=True, prores=True)
    out = tmp_path / "out"
    old = write_shot(shot, out)
    (old / "marker.txt").write_text("the older complete output")
    owner, _, writer = writer.rpartition(".")
    owner = getattr(export, owner) if owner else export
    real = getattr(owner, writer)
    calls = {"n": 0}

    def failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:
            raise OSError("disk full")
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, writer, failing)
    with pytest.raises(OSError, match="disk full"):
        write_shot(shot, out)
    assert sorted(p.name for p in out.iterdir()) == [STEM]  # no partial folder left
    assert (out / STEM / "marker.txt").read_text() == "the older complete output"
    assert len(list((out / STEM / "exr").iterdir())) == N


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_the_files_are_the_same_bytes_whatever_the_writer_threads(base_shot, tmp_path, monkeypatch):
    shot = _with(base_shot, exr=True, bit_depth=16)
    trees = {}
    for threads in (1, 2, 4):
        monkeypatch.setattr(export, "write_threads", lambda threads=threads: threads)
        trees[threads] = _tree(write_shot(shot, tmp_path / str(threads)))
    assert len(trees[1]) == 3 * N + N + 5  # three PNG sequences, EXR; mp4, gif, strobe, json, toml
    assert trees[2] == trees[1] and trees[4] == trees[1]


@pytest.mark.parametrize("bits", [8, 16])
def test_each_pass_s_png_is_the_bytes_of_its_full_frame(base_shot, tmp_path, monkeypatch, bits):
    """The composite's PNG is told the rows its frame was drawn in, and the bands outside them are taken
    from the plate uncompared; the ball's and shadow's PNGs are made from their crops alone
    (``PngSequence.encode_over``). Every frame of every pass is checked against the full frame
    encoded band by band: no pixel differs outside the rows given, and each crop's file is the full
    frame's bytes."""
    from bouncecomp.export.png import PngSequence

    encode, over, calls = PngSequence.encode, PngSequence.encode_over, []
    init = PngSequence.__init__

    def keep(self, background):
        init(self, background)
        self._background_image = np.asarray(background)

    def checked(self, image, changed=None):
        assert changed is not None
        rows = np.flatnonzero(np.any((np.asarray(image) != self._background_image).reshape(len(image), -1), axis=1))
        assert len(rows) == 0 or changed[0] <= rows[0] and rows[-1] < changed[1]
        calls.append("comp")
        return encode(self, image, None)

    def checked_over(self, patch, x0, y0):
        frame = self._background_image.copy()
        Window.of(patch, x0, y0).paste(frame, patch)
        data = over(self, patch, x0, y0)
        assert data == encode(self, frame, None)
        calls.append("over")
        return data

    monkeypatch.setattr(PngSequence, "__init__", keep)
    monkeypatch.setattr(PngSequence, "encode", checked)
    monkeypatch.setattr(PngSequence, "encode_over", checked_over)
    checked_tree = _tree(write_shot(_with(base_shot, bit_depth=bits), tmp_path / "checked"))
    assert calls.count("comp") == N and calls.count("over") == 2 * N
    monkeypatch.setattr(PngSequence, "encode", encode)
    monkeypatch.setattr(PngSequence, "encode_over", over)
    assert _tree(write_shot(_with(base_shot, bit_depth=bits), tmp_path / "plain")) == checked_tree


def test_rendering_while_writing_gives_the_files_of_rendering_first(tmp_path):
    from bouncecomp.pipeline import render_frames, render_shot

    photo = room_photo(tmp_path / f"{STEM}.png")
    cfg = ShotConfig(ball=load_ball("tennis"), physics=PhysicsSettings(duration=0.5),
                     depth=DepthSettings(backend="prior"), export=ExportSettings(fps=12),
                     throw=Throw(start_uv=(40, 40), start_depth=2.0, direction=(1.0, -0.5, 0.0), speed=2.0))
    first = render_shot(compose(photo, cfg, render=False))
    streamed = compose(photo, cfg, render=False)
    made = []

    def frames():
        for i in render_frames(streamed):
            made.append(i)
            yield i

    a = _tree(write_shot(first, tmp_path / "first"))
    b = _tree(write_shot(streamed, tmp_path / "streamed", frames=frames()))
    assert made == list(range(len(streamed.frames))) and len(streamed.ball) == len(first.ball) == 6
    assert b == a
    assert "render" in streamed.timings


def test_file_writers_run_beside_the_caller_and_raise_the_first_failure():
    import threading

    started, release = threading.Event(), threading.Event()
    order = []

    def slow(name):
        started.set()
        assert release.wait(10)
        order.append(name)

    files = export.FileWriters(2)
    files.submit(slow, "a")  # returns at once: the write waits on the caller
    assert started.wait(10)
    release.set()
    files.wait()
    assert order == ["a"]

    def failing(name):
        raise OSError(f"no space for {name}")

    files.submit(failing, "b")
    with pytest.raises(OSError, match="no space for b"):
        files.wait()
    files.close()

    inline = export.FileWriters(1)  # one thread: written before submit returns
    inline.submit(order.append, "c")
    assert order == ["a", "c"]
    inline.close()


def test_an_ffmpeg_failure_is_a_shot_error_and_writes_nothing(base_shot, tmp_path, monkeypatch):
    # An encoder option ffmpeg refuses: the pipe must report ffmpeg's own message.
    monkeypatch.setattr(export, "_BT709", "scale=out_color_matrix=nonsense")
    out = tmp_path / "out"
    with pytest.raises(ShotError, match="ffmpeg failed"):
        write_shot(_with(base_shot, gif=False), out)
    assert list(out.iterdir()) == []


def test_the_strobe_is_written_while_the_encoders_finish_and_its_failure_stops_them(base_shot, tmp_path,
                                                                                     monkeypatch):
    # The MP4 and the GIF finish in their own processes while the strobe is drawn; a strobe that fails
    # kills them and leaves no output, no GIF frames and no encoder running.
    started, aborted = [], []
    for cls in (export.FFmpegPipe, export.PreviewGif):
        finish, abort = cls.finish, cls.abort
        monkeypatch.setattr(cls, "finish", lambda self, f=finish: (started.append(self), f(self))[1])
        monkeypatch.setattr(cls, "abort", lambda self, a=abort: (aborted.append(self), a(self))[1])

    def strobe(shot, path):
        assert {type(p) for p in started} == {export.FFmpegPipe, export.PreviewGif}
        assert all(p._proc is not None for p in started)  # both encoders already running to the end
        raise OSError("disk full")

    monkeypatch.setattr(export, "write_strobe", strobe)
    out = tmp_path / "out"
    with pytest.raises(OSError, match="disk full"):
        write_shot(base_shot, out)
    assert aborted == started and all(p._proc.poll() is not None for p in started)
    assert list(out.iterdir()) == []


def test_a_gif_ffmpeg_cannot_write_is_a_shot_error_and_leaves_no_frames_behind(tmp_path):
    gif = export.PreviewGif(tmp_path / "x.gif", 64, 48, 10.0)
    gif.send(0, np.zeros((48, 64, 3), np.uint8))
    (tmp_path / "x.gif").mkdir()  # the output's name taken by a folder: ffmpeg cannot write it
    gif.finish()
    with pytest.raises(ShotError, match="ffmpeg failed"):
        gif.close()
    assert [p.name for p in tmp_path.iterdir()] == ["x.gif"]  # the kept frames' raw file is gone


def test_an_ffmpeg_that_dies_midway_is_a_shot_error_at_the_next_send_or_close(tmp_path):
    # Frames reach ffmpeg from the pipe's own thread: its failure must still surface, once.
    pipe = export.h264_writer(tmp_path / "x.mp4", 64, 48, 24.0)
    frame = np.zeros((48, 64, 3), np.uint8)
    pipe.send(frame)
    pipe._proc.kill()
    with pytest.raises(ShotError, match="ffmpeg failed"):
        for _ in range(200):
            pipe.send(frame)
        pipe.close()
    pipe.abort()  # what the shot does after any failure: harmless now


def test_abort_returns_even_with_the_queue_lock_left_taken(tmp_path):
    # SIGTERM in a batch worker can stop the sender inside the queue with its lock taken: abort must not
    # wait on that lock (a worker once hung there for good).
    import threading

    pipe = export.h264_writer(tmp_path / "x.mp4", 64, 48, 24.0)
    pipe.send(np.zeros((48, 64, 3), np.uint8))
    pipe._queue.mutex.acquire()  # what the interrupted sender leaves behind
    done = threading.Event()
    threading.Thread(target=lambda: (pipe.abort(), done.set()), daemon=True).start()
    assert done.wait(20), "abort waited on the queue's lock"
    assert pipe._proc.poll() is not None


def test_the_pipe_sends_every_frame_in_order(tmp_path):
    frames = [np.full((48, 64, 3), 40 * k, np.uint8) for k in range(6)]
    pipe = export.FFmpegPipe(tmp_path / "x.rgb", [*export._raw_input("rgb24", 64, 48, 24.0), "-f", "rawvideo"])
    pipe.QUEUE_BYTES = 1  # one frame waits at a time: the sender blocks on the feeder
    for f in frames:
        pipe.send(f)
    pipe.close()
    assert (tmp_path / "x.rgb").read_bytes() == b"".join(f.tobytes() for f in frames)


# ---------------------------------------------------------------------------
# Pass functions on synthetic crops
# ---------------------------------------------------------------------------
def test_pass_functions_on_a_synthetic_crop():
    rgba = np.zeros((4, 4, 4), np.float32)
    rgba[1:3, 1:3] = (0.5, 0.25, 0.0, 1.0)
    rgba[0, 0] = (1.0, 1.0, 1.0, 0.5)   # a half-covered edge pixel, straight colour white
    rgba[3, 3] = (0.7, 0.7, 0.7, 0.0)   # stray colour under zero alpha
    depth = np.where(rgba[..., 3] > 0, 3.0, 0.0).astype(np.float32)
    crop = BallCrop(rgba, depth, 2, 1)
    png = export.ball_srgb(crop, 8, 6, 8)
    assert png.shape == (6, 8, 4) and png[1, 2].tolist() == [255, 255, 255, 128]
    assert png[4, 5].tolist() == [0, 0, 0, 0]  # no stray colour where alpha is 0
    assert png[2, 3, 0] == round(float(linear_to_srgb(0.5)) * 255)
    ch = export.exr_channels(crop, None, 8, 6)
    assert float(ch["ball.R"][1, 2]) == 0.5 and float(ch["ball.A"][1, 2]) == 0.5  # premultiplied
    assert float(ch["depth.Z"][2, 3]) == 3.0 and float(ch["depth.Z"][4, 5]) == 0.0
    assert (ch["shadow.Y"] == 1).all()
    # a crop hanging over the edge of the photo is clipped, not an error
    over_edge = export.ball_srgb(BallCrop(rgba, depth, 6, 4), 8, 6, 16)
    assert over_edge.dtype == np.uint16 and over_edge[5, 7, 3] == 65535
    matte = export.shadow_matte(ShadowCrop(np.full((2, 2), 0.25, np.float32), 7, 5), 8, 6, 16)
    assert matte.shape == (6, 8) and matte[5, 7] == round(float(linear_to_srgb(0.25)) * 65535)
    assert (matte[:5] == 65535).all()
