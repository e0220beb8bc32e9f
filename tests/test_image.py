"""Photo loading: formats, orientation, colour modes, EXIF focal length, errors.

Every input is generated in tmp_path with Pillow from seeded synthetic arrays.
"""
from __future__ import annotations

import builtins
import io
import math
import os
import struct
import zlib

import numpy as np
import pytest
from PIL import Image, ImageCms, ImageFile

from bouncecomp.camera import Intrinsics
from bouncecomp.config import CameraSettings
from bouncecomp.errors import EXIT_BAD_INPUT, InputError
from bouncecomp.image import (
    Photo,
    is_photo_path,
    load_photo,
    photo_intrinsics,
    working_copy,
)

RED, GREEN, BLUE, WHITE = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 255)
H, W = 48, 64  # landscape, so a 90 degree turn shows in the shape


def quadrants(h: int = H, w: int = W) -> np.ndarray:
    """(h, w, 3) uint8 with a different flat colour in each quadrant: asymmetric under
    every rotation and mirror, and flat enough to survive JPEG."""
    a = np.zeros((h, w, 3), np.uint8)
    a[: h // 2, : w // 2] = RED      # top-left
    a[: h // 2, w // 2:] = GREEN     # top-right
    a[h // 2:, : w // 2] = BLUE      # bottom-left
    a[h // 2:, w // 2:] = WHITE      # bottom-right
    return a


def noise(h: int = H, w: int = W, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def corner(rgb: np.ndarray, which: str, inset: int = 4) -> np.ndarray:
    """Colour a few pixels in from a corner ("tl", "tr", "bl", "br"), away from JPEG ringing."""
    r = inset if which[0] == "t" else rgb.shape[0] - 1 - inset
    c = inset if which[1] == "l" else rgb.shape[1] - 1 - inset
    return rgb[r, c].astype(int)


def assert_colour(actual: np.ndarray, expected, tol: int = 12) -> None:
    assert np.all(np.abs(np.asarray(actual, int) - np.asarray(expected, int)) <= tol), (actual, expected)


def save(tmp_path, name: str, im: Image.Image, **kwargs) -> str:
    path = tmp_path / name
    im.save(path, **kwargs)
    return str(path)


def exif_with(orientation: int | None = None, focal_35mm=None) -> bytes:
    """An EXIF block with Orientation (IFD0) and FocalLengthIn35mmFilm (Exif IFD).

    As bytes: Pillow's PNG writer silently drops an Exif object whose IFD0 is
    empty (it tests the mapping for truth), sub-IFD and all.
    """
    exif = Image.Exif()
    if orientation is not None:
        exif[0x0112] = orientation
    if focal_35mm is not None:
        exif.get_ifd(0x8769)[0xA405] = focal_35mm
    return exif.tobytes()


def png16(arr: np.ndarray) -> bytes:
    """A 16-bit RGB (colour type 2) PNG, written by hand: Pillow cannot write one."""
    h, w, _ = arr.shape
    raw = b"".join(b"\x00" + arr[y].astype(">u2").tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def linear_rgb_icc(description: str = "Linear test RGB") -> bytes:
    """A minimal ICC v2 matrix/TRC display profile: sRGB primaries, gamma 1.0.

    ImageCms can only create sRGB / LAB / XYZ profiles, so a wide-gamut-style
    "not sRGB" RGB profile is assembled here by hand.
    """
    def s15(x: float) -> bytes:  # s15Fixed16Number
        return struct.pack(">i", round(x * 65536))

    def xyz(x: float, y: float, z: float) -> bytes:
        return b"XYZ " + b"\0" * 4 + s15(x) + s15(y) + s15(z)

    curv = b"curv" + b"\0" * 4 + struct.pack(">IH", 1, 256) + b"\0\0"  # one entry: gamma 1.0 (u8Fixed8)
    text = description.encode("ascii") + b"\0"
    desc = (b"desc" + b"\0" * 4 + struct.pack(">I", len(text)) + text
            + struct.pack(">II", 0, 0) + b"\0\0" + b"\0" + b"\0" * 67)
    tags = [(b"desc", desc), (b"wtpt", xyz(0.9642, 1.0, 0.8249)),
            (b"rXYZ", xyz(0.4361, 0.2225, 0.0139)), (b"gXYZ", xyz(0.3851, 0.7169, 0.0971)),
            (b"bXYZ", xyz(0.1431, 0.0606, 0.7141)), (b"rTRC", curv), (b"gTRC", curv), (b"bTRC", curv)]
    offset = 128 + 4 + 12 * len(tags)
    table, data = b"", b""
    for sig, body in tags:
        body += b"\0" * (-len(body) % 4)
        table += sig + struct.pack(">II", offset + len(data), len(body))
        data += body
    header = (struct.pack(">I", offset + len(data)) + b"\0" * 4 + struct.pack(">I", 0x02100000)
              + b"mntrRGB XYZ " + b"\0" * 12 + b"acsp" + b"\0" * 28
              + s15(0.9642) + s15(1.0) + s15(0.8249) + b"\0" * 48)
    return header + struct.pack(">I", len(tags)) + table + data


# ---------------------------------------------------------------------------
# Formats
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("ext, kwargs, lossless", [
    ("jpg", {"quality": 95}, False),
    ("png", {}, True),
    ("webp", {"lossless": True}, True),
    ("webp", {"quality": 90}, False),
    ("tif", {}, True),
    ("tiff", {"compression": "tiff_lzw"}, True),
    ("bmp", {}, True),
])
def test_formats_round_trip(tmp_path, ext, kwargs, lossless):
    src = noise() if lossless else quadrants()
    path = save(tmp_path, f"photo.{ext}", Image.fromarray(src), **kwargs)
    photo = load_photo(path)
    assert isinstance(photo, Photo)
    assert photo.rgb.shape == (H, W, 3) and photo.rgb.dtype == np.uint8
    assert (photo.width, photo.height) == (W, H)
    assert photo.path == path
    assert photo.focal_35mm is None
    if lossless:
        np.testing.assert_array_equal(photo.rgb, src)
    else:
        for which, colour in zip(("tl", "tr", "bl", "br"), (RED, GREEN, BLUE, WHITE)):
            assert_colour(corner(photo.rgb, which), colour)


def test_photo_pixels_are_read_only(tmp_path):
    photo = load_photo(save(tmp_path, "p.png", Image.fromarray(noise())))
    assert photo.rgb.flags.c_contiguous
    with pytest.raises(ValueError):
        photo.rgb[0, 0, 0] = 1


@pytest.mark.parametrize("ext, kwargs, lossless", [
    ("tif", {}, True),
    ("webp", {"lossless": True}, True),
    ("jpg", {"format": "MPO", "quality": 95}, False),  # the multi-picture JPEG of stereo / 3D cameras
])
def test_multi_frame_files_use_first_frame(tmp_path, ext, kwargs, lossless):
    first, second = (noise(seed=1), noise(seed=2)) if lossless else (quadrants(), quadrants()[::-1].copy())
    path = str(tmp_path / f"pages.{ext}")
    Image.fromarray(first).save(path, save_all=True, append_images=[Image.fromarray(second)], **kwargs)
    photo = load_photo(path)
    if lossless:
        np.testing.assert_array_equal(photo.rgb, first)
    else:
        assert_colour(corner(photo.rgb, "tl"), RED)
    assert any("first of 2 frames" in n for n in photo.notes)


# ---------------------------------------------------------------------------
# EXIF orientation
# ---------------------------------------------------------------------------
# EXIF orientation -> how the stored pixels turn into the displayed ones, and where
# the stored top-left (red) quadrant ends up on display.
ORIENTATIONS = {
    3: (lambda a: np.rot90(a, 2), "br"),   # upside down: rotate 180
    6: (lambda a: np.rot90(a, -1), "tr"),  # camera turned right: rotate 90 clockwise to view
    8: (lambda a: np.rot90(a, 1), "bl"),   # camera turned left: rotate 90 counter-clockwise
}


@pytest.mark.parametrize("orientation", sorted(ORIENTATIONS))
@pytest.mark.parametrize("ext", ["png", "jpg", "webp", "tif"])
def test_exif_orientation_is_applied(tmp_path, orientation, ext):
    src = quadrants()
    im = Image.fromarray(src)
    if ext == "tif":
        # TIFF keeps orientation in its own IFD (tag 274) rather than an EXIF block.
        path = save(tmp_path, f"o{orientation}.tif", im, tiffinfo={274: orientation})
    else:
        extra = {"quality": 95} if ext == "jpg" else {"lossless": True} if ext == "webp" else {}
        path = save(tmp_path, f"o{orientation}.{ext}", im, exif=exif_with(orientation), **extra)
    photo = load_photo(path)
    display, red_corner = ORIENTATIONS[orientation]
    expected = display(src)
    assert photo.rgb.shape == expected.shape
    assert_colour(corner(photo.rgb, red_corner), RED)
    if ext != "jpg":
        np.testing.assert_array_equal(photo.rgb, expected)
    assert f"applied EXIF orientation {orientation}" in photo.notes


def test_orientation_6_makes_landscape_pixels_portrait(tmp_path):
    path = save(tmp_path, "o6.jpg", Image.fromarray(quadrants()), exif=exif_with(6))
    photo = load_photo(path)
    assert (photo.width, photo.height) == (H, W)
    # Rotating the stored image 90 degrees clockwise: top-left red -> top-right,
    # bottom-left blue -> top-left, top-right green -> bottom-right.
    assert_colour(corner(photo.rgb, "tl"), BLUE)
    assert_colour(corner(photo.rgb, "tr"), RED)
    assert_colour(corner(photo.rgb, "br"), GREEN)
    assert_colour(corner(photo.rgb, "bl"), WHITE)


def test_no_or_normal_orientation_leaves_pixels(tmp_path):
    src = noise()
    photo = load_photo(save(tmp_path, "o1.png", Image.fromarray(src), exif=exif_with(1)))
    np.testing.assert_array_equal(photo.rgb, src)
    assert not any("orientation" in n for n in photo.notes)


def _heic(tmp_path, name: str, rgb: np.ndarray, **kwargs) -> str:
    import pillow_heif

    pillow_heif.register_heif_opener()
    return save(tmp_path, name, Image.fromarray(rgb), quality=95, **kwargs)


def test_heic_from_a_phone_is_read_with_its_orientation_and_focal_length(tmp_path):
    path = _heic(tmp_path, "phone.heic", quadrants(), exif=exif_with(6, focal_35mm=26))
    photo = load_photo(path)
    assert (photo.width, photo.height) == (H, W)  # stored landscape, shown portrait
    assert_colour(corner(photo.rgb, "tl"), BLUE)
    assert_colour(corner(photo.rgb, "tr"), RED)
    assert_colour(corner(photo.rgb, "br"), GREEN)
    assert photo.focal_35mm == 26


def test_a_truncated_heic_is_one_clear_error(tmp_path):
    path = tmp_path / "cut.heic"
    data = open(_heic(tmp_path, "whole.heic", noise()), "rb").read()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated or corrupt image") as info:
        load_photo(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    head = tmp_path / "head.heic"
    head.write_bytes(data[:20])  # the ftyp box alone
    with pytest.raises(InputError, match="HEIF/HEIC"):
        load_photo(head)


def test_the_heif_plugin_is_loaded_for_heif_files_only(tmp_path):
    """A fresh process reading a PNG never imports pillow-heif (0.1 s); one reading a HEIC gets it, and the
    photo (photo_pixels too), without having registered anything itself."""
    import json
    import subprocess
    import sys

    heic = _heic(tmp_path, "phone.heic", quadrants())
    png = save(tmp_path, "plain.png", Image.fromarray(quadrants()))
    gif = save(tmp_path, "anim.gif", Image.fromarray(quadrants()))
    text = tmp_path / "notes.jpg"
    text.write_text("not a photo at all\n")
    cut = tmp_path / "cut.png"
    cut.write_bytes(open(png, "rb").read()[:40])
    probe = ("import json, sys\nfrom bouncecomp.errors import InputError\n"
             "from bouncecomp.image import load_photo, photo_pixels\n"
             "n = photo_pixels(sys.argv[1])\n"
             "try:\n    got = list(load_photo(sys.argv[1]).rgb.shape)\n"
             "except InputError as exc:\n    got = str(exc)\n"
             "print(json.dumps([n, got, 'pillow_heif' in sys.modules]))")
    got = {}
    for name, path in (("png", png), ("heic", heic), ("gif", gif), ("text", text), ("cut", cut)):
        run = subprocess.run([sys.executable, "-c", probe, str(path)], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr
        got[name] = json.loads(run.stdout.strip().splitlines()[-1])
    assert got["png"] == [W * H, [H, W, 3], False]
    assert got["heic"] == [W * H, [H, W, 3], True]
    # A file that is none of the formats still gets its own reason, in a process that never loaded the plugin.
    assert got["gif"][2] is False and "GIF is not a supported photo format" in got["gif"][1]
    assert got["text"][2] is False and "unrecognised file contents" in got["text"][1]
    assert got["cut"][2] is False and "PNG" in got["cut"][1] and "'HEIF'" not in got["cut"][1]


# ---------------------------------------------------------------------------
# EXIF focal length and intrinsics
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("ext", ["jpg", "png", "webp"])
def test_exif_focal_length_in_35mm_film_is_read(tmp_path, ext):
    path = save(tmp_path, f"f.{ext}", Image.fromarray(quadrants()), exif=exif_with(focal_35mm=26))
    photo = load_photo(path)
    assert photo.focal_35mm == pytest.approx(26.0)


def test_exif_focal_read_alongside_orientation(tmp_path):
    path = save(tmp_path, "f6.jpg", Image.fromarray(quadrants()), exif=exif_with(6, 28))
    photo = load_photo(path)
    assert photo.focal_35mm == pytest.approx(28.0)
    assert photo.rgb.shape == (W, H, 3)


def test_exif_focal_zero_means_unknown(tmp_path):
    photo = load_photo(save(tmp_path, "f0.jpg", Image.fromarray(quadrants()), exif=exif_with(focal_35mm=0)))
    assert photo.focal_35mm is None
    assert any("ignored EXIF FocalLengthIn35mmFilm" in n for n in photo.notes)


def test_intrinsics_from_exif_26mm_on_4000x3000():
    K = photo_intrinsics(4000, 3000, 26.0, CameraSettings())
    # 35 mm equivalence is on the diagonal: 5000 px <-> 43.2666 mm.
    expected = 26.0 * 5000.0 / 43.2666
    assert K.source == "exif"
    assert K.fx == pytest.approx(expected, rel=1e-5) and K.fy == K.fx
    assert K.fx == pytest.approx(3004.6, abs=0.1)
    assert (K.width, K.height) == (4000, 3000)
    assert (K.cx, K.cy) == (1999.5, 1499.5)
    # A 26 mm-equivalent phone main camera: about 69 degrees across the long side.
    assert K.fov_deg == pytest.approx(2 * math.degrees(math.atan(2000 / expected)))
    assert 65 < K.fov_deg < 72


def test_intrinsics_exif_same_for_portrait():
    landscape = photo_intrinsics(4000, 3000, 26.0, CameraSettings())
    portrait = photo_intrinsics(3000, 4000, 26.0, CameraSettings())
    assert portrait.fx == pytest.approx(landscape.fx)


def test_intrinsics_from_loaded_photo(tmp_path):
    photo = load_photo(save(tmp_path, "f.jpg", Image.fromarray(quadrants()), exif=exif_with(focal_35mm=26)))
    K = photo_intrinsics(photo.width, photo.height, photo.focal_35mm, CameraSettings())
    assert K.source == "exif"
    assert K.fx == pytest.approx(26.0 * math.hypot(W, H) / math.hypot(36, 24))


@pytest.mark.parametrize("focal_35mm", [None, 0.0, -5.0])
def test_intrinsics_fall_back_to_fov(focal_35mm):
    camera = CameraSettings(fov=70.0)
    K = photo_intrinsics(4000, 3000, focal_35mm, camera)
    assert K == Intrinsics.from_fov(4000, 3000, 70.0)
    assert K.source == "fov"
    assert K.fov_deg == pytest.approx(70.0)


def test_intrinsics_focal_px_overrides_exif_and_fov():
    K = photo_intrinsics(4000, 3000, 26.0, CameraSettings(fov=90.0, focal_px=3210.0))
    assert K.source == "focal-px"
    assert (K.fx, K.fy) == (3210.0, 3210.0)


@pytest.mark.parametrize("camera", [CameraSettings(focal_px=0.0), CameraSettings(focal_px=-1.0),
                                    CameraSettings(focal_px=float("nan")), CameraSettings(fov=200.0)])
def test_intrinsics_bad_settings_are_input_errors(camera):
    with pytest.raises(InputError):
        photo_intrinsics(4000, 3000, None, camera)


# ---------------------------------------------------------------------------
# Colour modes
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("ext", ["png", "jpg", "tif", "bmp", "webp"])
def test_grayscale_becomes_rgb(tmp_path, ext):
    gray = np.tile(np.linspace(0, 255, W).astype(np.uint8), (H, 1))
    extra = {"lossless": True} if ext == "webp" else {"quality": 100} if ext == "jpg" else {}
    photo = load_photo(save(tmp_path, f"g.{ext}", Image.fromarray(gray, "L"), **extra))
    assert photo.rgb.shape == (H, W, 3) and photo.rgb.dtype == np.uint8
    tol = 3 if ext == "jpg" else 0
    for c in range(3):
        assert np.abs(photo.rgb[:, :, c].astype(int) - gray).max() <= tol
    if ext != "webp":  # WebP has no grayscale mode: Pillow hands back RGB
        assert "converted grayscale to RGB" in photo.notes


def test_bilevel_becomes_rgb(tmp_path):
    bits = (noise()[:, :, 0] > 127)
    photo = load_photo(save(tmp_path, "b.png", Image.fromarray(bits)))
    assert photo.rgb.shape == (H, W, 3)
    np.testing.assert_array_equal(photo.rgb[:, :, 1], np.where(bits, 255, 0))


@pytest.mark.parametrize("ext", ["png", "bmp", "tif"])
def test_palette_becomes_rgb(tmp_path, ext):
    src = quadrants()
    im = Image.fromarray(src).quantize(colors=4)
    assert im.mode == "P"
    photo = load_photo(save(tmp_path, f"p.{ext}", im))
    np.testing.assert_array_equal(photo.rgb, np.asarray(im.convert("RGB")))
    assert_colour(corner(photo.rgb, "tl"), RED, tol=0)
    assert any(n.startswith("converted palette to RGB") for n in photo.notes)


def test_palette_transparency_flattens_onto_white(tmp_path):
    im = Image.new("P", (W, H), 0)
    im.putpalette([0, 0, 0, 255, 0, 0] + [0] * (254 * 3))
    im.paste(1, (0, 0, W // 2, H))  # left half: red, index 1
    path = save(tmp_path, "pt.png", im, transparency=0)  # index 0 (black) is transparent
    photo = load_photo(path)
    assert_colour(corner(photo.rgb, "tl"), RED, tol=0)
    assert_colour(corner(photo.rgb, "tr"), WHITE, tol=0)  # not black
    assert any("flattened alpha onto white" in n for n in photo.notes)


@pytest.mark.parametrize("ext", ["jpg", "tif"])
def test_cmyk_becomes_rgb(tmp_path, ext):
    im = Image.new("CMYK", (W, H), (0, 255, 255, 0))  # magenta + yellow = red
    im.paste((255, 0, 255, 0), (W // 2, 0, W, H))     # cyan + yellow = green
    extra = {"quality": 95} if ext == "jpg" else {}
    photo = load_photo(save(tmp_path, f"cmyk.{ext}", im, **extra))
    assert photo.rgb.shape == (H, W, 3) and photo.rgb.dtype == np.uint8
    assert_colour(corner(photo.rgb, "tl"), RED)
    assert_colour(corner(photo.rgb, "tr"), GREEN)
    assert "converted CMYK to RGB" in photo.notes


def test_16bit_grayscale_png_scales_by_range(tmp_path):
    a = np.zeros((H, W), np.uint16)
    a[:, : W // 3] = 65535
    a[:, W // 3: 2 * W // 3] = 32768
    im = Image.fromarray(a)
    assert im.mode == "I;16"
    photo = load_photo(save(tmp_path, "g16.png", im))
    assert photo.rgb.shape == (H, W, 3) and photo.rgb.dtype == np.uint8
    assert (photo.rgb[:, 0] == 255).all()             # full scale is white, ...
    assert np.abs(photo.rgb[:, W // 2].astype(int) - 128).max() <= 1  # ... half scale is mid-grey,
    assert (photo.rgb[:, -1] == 0).all()             # not clipped at 255 -> all white
    assert any("16-bit" in n for n in photo.notes)


def test_16bit_rgb_png_scales_by_range(tmp_path):
    a = np.zeros((H, W, 3), np.uint16)
    a[..., 0], a[..., 1], a[..., 2] = 65535, 32768, 0
    path = tmp_path / "rgb16.png"
    path.write_bytes(png16(a))
    photo = load_photo(path)
    assert photo.rgb.shape == (H, W, 3) and photo.rgb.dtype == np.uint8
    assert (photo.rgb[..., 0] == 255).all()
    assert np.abs(photo.rgb[..., 1].astype(int) - 128).max() <= 1
    assert (photo.rgb[..., 2] == 0).all()


@pytest.mark.parametrize("mode", ["I;16", "I;16B"])
def test_16bit_tiff_scales_by_range(tmp_path, mode):
    a = np.full((H, W), 65535, np.uint16)
    a[:, : W // 2] = 32768
    im = Image.fromarray(a.astype(">u2" if mode == "I;16B" else "<u2"))
    assert im.mode == mode
    photo = load_photo(save(tmp_path, f"g16_{mode[-1]}.tif", im))
    assert photo.rgb.shape == (H, W, 3)
    assert np.abs(corner(photo.rgb, "tl") - 128).max() <= 1
    assert (corner(photo.rgb, "tr") == 255).all()


def test_32bit_integer_tiff_becomes_rgb(tmp_path):
    a = np.zeros((H, W), np.int32)
    a[:, W // 2:] = 100_000
    photo = load_photo(save(tmp_path, "i32.tif", Image.fromarray(a, "I")))
    assert photo.rgb.shape == (H, W, 3) and photo.rgb.dtype == np.uint8
    assert (corner(photo.rgb, "tr") == 255).all() and (corner(photo.rgb, "tl") == 0).all()


def test_float_tiff_in_unit_range(tmp_path):
    a = np.full((H, W), 0.5, np.float32)
    a[:, W // 2:] = 1.0
    photo = load_photo(save(tmp_path, "f.tif", Image.fromarray(a, "F")))
    assert photo.rgb.shape == (H, W, 3) and photo.rgb.dtype == np.uint8
    assert (corner(photo.rgb, "tl") == 128).all()
    assert (corner(photo.rgb, "tr") == 255).all()


def test_float_tiff_beyond_one_and_nan(tmp_path):
    a = np.full((H, W), 2.0, np.float32)
    a[:, W // 2:] = 4.0
    a[0, 0] = np.nan
    photo = load_photo(save(tmp_path, "hdr.tif", Image.fromarray(a, "F")))
    assert (corner(photo.rgb, "tr") == 255).all()
    assert (corner(photo.rgb, "tl") == 128).all()
    assert (photo.rgb[0, 0] == 0).all()


@pytest.mark.parametrize("ext", ["png", "webp", "tif"])
def test_alpha_flattens_onto_white(tmp_path, ext):
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[:, : W // 2] = (255, 0, 0, 255)        # opaque red
    rgba[:, W // 2:] = (0, 0, 0, 0)             # fully transparent (black underneath)
    rgba[: H // 2, W // 2:] = (0, 0, 255, 128)  # half-transparent blue
    extra = {"lossless": True, "exact": True} if ext == "webp" else {}
    photo = load_photo(save(tmp_path, f"a.{ext}", Image.fromarray(rgba, "RGBA"), **extra))
    assert photo.rgb.shape == (H, W, 3) and photo.rgb.dtype == np.uint8
    assert_colour(corner(photo.rgb, "tl"), RED, tol=0)
    assert_colour(corner(photo.rgb, "br"), WHITE, tol=0)
    assert_colour(corner(photo.rgb, "tr"), (127, 127, 255), tol=1)  # blue half over white
    assert any("flattened alpha onto white" in n for n in photo.notes)


def test_grayscale_alpha_flattens_onto_white(tmp_path):
    la = np.zeros((H, W, 2), np.uint8)
    la[:, : W // 2] = (60, 255)
    la[:, W // 2:] = (0, 0)
    photo = load_photo(save(tmp_path, "la.png", Image.fromarray(la, "LA")))
    assert_colour(corner(photo.rgb, "tl"), (60, 60, 60), tol=0)
    assert_colour(corner(photo.rgb, "tr"), WHITE, tol=0)


def test_opaque_alpha_is_dropped_without_change(tmp_path):
    src = noise()
    rgba = np.dstack([src, np.full((H, W), 255, np.uint8)])
    photo = load_photo(save(tmp_path, "opaque.png", Image.fromarray(rgba, "RGBA")))
    np.testing.assert_array_equal(photo.rgb, src)


def test_srgb_icc_profile_leaves_pixels(tmp_path):
    src = noise()
    icc = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    photo = load_photo(save(tmp_path, "srgb.png", Image.fromarray(src), icc_profile=icc))
    np.testing.assert_array_equal(photo.rgb, src)
    assert not any("ICC" in n for n in photo.notes)


@pytest.mark.parametrize("mode", ["RGB", "RGBA"])
def test_non_srgb_icc_profile_is_converted_to_srgb(tmp_path, mode):
    # Mid-grey in a linear-light profile is brighter once encoded as sRGB:
    # linear 0.502 -> sRGB 0.737 -> 188.
    im = Image.new(mode, (W, H), (128, 128, 128, 255)[: len(mode)])
    photo = load_photo(save(tmp_path, f"linear_{mode}.png", im, icc_profile=linear_rgb_icc()))
    assert np.abs(photo.rgb.astype(int) - 188).max() <= 2
    assert "converted colours from ICC profile 'Linear test RGB' to sRGB" in photo.notes


def test_unreadable_icc_profile_is_ignored_with_a_note(tmp_path):
    src = noise()
    photo = load_photo(save(tmp_path, "badicc.png", Image.fromarray(src), icc_profile=b"not a profile"))
    np.testing.assert_array_equal(photo.rgb, src)
    assert any("ICC profile" in n for n in photo.notes)


# ---------------------------------------------------------------------------
# Working copy
# ---------------------------------------------------------------------------
def test_working_copy_downscales_long_side_to_max():
    rgb = np.zeros((3000, 5000, 3), np.uint8)
    rgb[:, 2500:] = 200
    small, scale = working_copy(rgb)
    assert scale == pytest.approx(4096 / 5000)
    assert small.shape == (round(3000 * 4096 / 5000), 4096, 3) == (2458, 4096, 3)
    assert small.dtype == np.uint8
    # INTER_AREA keeps flat regions flat and averages at the edge.
    assert small[:, :2000].max() == 0 and small[:, 2100:].min() == 200


def test_working_copy_portrait_and_custom_max_side():
    small, scale = working_copy(np.zeros((1000, 600, 3), np.uint8), max_side=500)
    assert small.shape == (500, 300, 3)
    assert scale == 0.5


def test_working_copy_small_image_untouched():
    rgb = noise(300, 400)
    same, scale = working_copy(rgb)
    assert same is rgb and scale == 1.0
    exact, scale = working_copy(np.zeros((4096, 10, 3), np.uint8))
    assert exact.shape == (4096, 10, 3) and scale == 1.0


def test_working_copy_keeps_two_pixels_across_a_strip():
    """A 3000x2 strip at 1920 would round to 1 pixel tall, which no later stage takes."""
    small, _ = working_copy(np.zeros((2, 3000, 3), np.uint8), max_side=1920)
    assert small.shape == (2, 1920, 3)
    small, _ = working_copy(np.zeros((3000, 3), np.uint8), max_side=1000)
    assert small.shape == (1000, 2)


def test_working_copy_matches_scaled_intrinsics():
    rgb = np.zeros((3000, 5000, 3), np.uint8)
    K = photo_intrinsics(5000, 3000, 26.0, CameraSettings())
    small, scale = working_copy(rgb)
    Ks = K.scaled(small.shape[1], small.shape[0])
    assert Ks.fx == pytest.approx(K.fx * scale)
    assert Ks.fy == pytest.approx(K.fy * scale, rel=2e-4)  # the short side is rounded


# ---------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------
def assert_input_error(path, reason: str) -> InputError:
    with pytest.raises(InputError) as info:
        load_photo(path)
    err = info.value
    message = str(err)
    assert str(path) in message, message
    assert reason in message, message
    assert "\n" not in message
    assert err.path == str(path)
    assert err.exit_code == EXIT_BAD_INPUT
    return err


def test_missing_file(tmp_path):
    assert_input_error(tmp_path / "nope.jpg", "file not found")


def test_directory(tmp_path):
    (tmp_path / "folder.jpg").mkdir()
    assert_input_error(tmp_path / "folder.jpg", "is a directory, not a photo")


def test_empty_file(tmp_path):
    (tmp_path / "empty.jpg").write_bytes(b"")
    assert_input_error(tmp_path / "empty.jpg", "file is empty")


def test_text_file(tmp_path):
    (tmp_path / "notes.jpg").write_text("this is not a photo\n" * 20)
    assert_input_error(tmp_path / "notes.jpg", "not an image Pillow can read (")


def test_unsupported_image_format(tmp_path):
    path = save(tmp_path, "anim.gif", Image.fromarray(quadrants()))
    err = assert_input_error(path, "not an image Pillow can read (")
    assert "GIF" in str(err)


def _jpeg_bytes(**kwargs) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(noise(96, 128)).save(buf, "JPEG", **kwargs)
    return buf.getvalue()


@pytest.mark.parametrize("progressive", [False, True])
@pytest.mark.parametrize("keep", [0.5, 0.9, -2])
def test_truncated_jpeg(tmp_path, progressive, keep):
    data = _jpeg_bytes(progressive=progressive)
    cut = len(data) + keep if keep < 0 else int(len(data) * keep)
    path = tmp_path / "cut.jpg"
    path.write_bytes(data[:cut])
    assert_input_error(path, "truncated or corrupt image (")


def test_truncated_jpeg_detected_even_if_pillow_was_told_to_pad(tmp_path, monkeypatch):
    # Some library may switch this on globally; a grey-padded photo is still wrong here.
    monkeypatch.setattr(ImageFile, "LOAD_TRUNCATED_IMAGES", True)
    data = _jpeg_bytes()
    path = tmp_path / "cut.jpg"
    path.write_bytes(data[: len(data) // 2])
    assert_input_error(path, "truncated or corrupt image (")
    assert ImageFile.LOAD_TRUNCATED_IMAGES is True  # the caller's setting is restored


def test_loader_leaves_pillow_settings_as_found(tmp_path):
    before = ImageFile.LOAD_TRUNCATED_IMAGES, Image.MAX_IMAGE_PIXELS
    load_photo(save(tmp_path, "p.png", Image.fromarray(noise())))
    assert (ImageFile.LOAD_TRUNCATED_IMAGES, Image.MAX_IMAGE_PIXELS) == before
    assert ImageFile.LOAD_TRUNCATED_IMAGES is False


@pytest.mark.parametrize("ext", ["png", "webp", "tif", "bmp"])
def test_truncated_other_formats(tmp_path, ext):
    src = tmp_path / f"whole.{ext}"
    Image.fromarray(noise(96, 128)).save(src)
    data = src.read_bytes()
    path = tmp_path / f"cut.{ext}"
    path.write_bytes(data[: len(data) // 2])
    assert_input_error(path, "truncated or corrupt image (")


def test_jpeg_header_only(tmp_path):
    path = tmp_path / "head.jpg"
    path.write_bytes(b"\xff\xd8\xff\xe0" + b"\x00" * 12)
    assert_input_error(path, "truncated or corrupt image (")


@pytest.mark.parametrize("size", [(1, 40), (40, 1), (1, 1)])
def test_image_too_small(tmp_path, size):
    path = save(tmp_path, "thin.png", Image.new("RGB", size, RED))
    assert_input_error(path, f"image is too small ({size[0]}x{size[1]})")


def test_permission_denied(tmp_path, monkeypatch):
    path = save(tmp_path, "locked.png", Image.fromarray(noise()))
    real_open = builtins.open

    def guarded_open(file, *args, **kwargs):
        if os.fspath(file) == path:
            raise PermissionError(13, "Permission denied", path)
        return real_open(file, *args, **kwargs)

    # Tests may run as root, for whom chmod 000 does not lock a file.
    monkeypatch.setattr(builtins, "open", guarded_open)
    assert_input_error(path, "permission denied")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root reads any file")
def test_permission_denied_for_real(tmp_path):
    path = save(tmp_path, "locked.png", Image.fromarray(noise()))
    os.chmod(path, 0)
    try:
        assert_input_error(path, "permission denied")
    finally:
        os.chmod(path, 0o644)


@pytest.mark.parametrize("ext", ["jpg", "png", "webp", "tif", "bmp"])
def test_damaged_files_only_raise_input_error(tmp_path, ext):
    """Seeded truncations and byte flips: a loaded photo or an InputError, never a traceback."""
    rng = np.random.default_rng(7)
    src = tmp_path / f"whole.{ext}"
    Image.fromarray(noise(32, 48)).save(src, exif=exif_with(6, 26)) if ext != "bmp" else \
        Image.fromarray(noise(32, 48)).save(src)
    data = src.read_bytes()
    path = tmp_path / f"damaged.{ext}"
    for i in range(60):
        damaged = bytearray(data)
        if i % 3 == 0:
            damaged = damaged[: int(rng.integers(1, len(data)))]
        else:
            for _ in range(int(rng.integers(1, 6))):
                damaged[int(rng.integers(0, len(damaged)))] = int(rng.integers(0, 256))
        path.write_bytes(bytes(damaged))
        try:
            photo = load_photo(path)
        except InputError as err:
            assert str(path) in str(err)
        else:
            assert photo.rgb.dtype == np.uint8 and photo.rgb.ndim == 3 and photo.rgb.shape[2] == 3


# ---------------------------------------------------------------------------
# is_photo_path
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["a.jpg", "a.JPEG", "b.png", "c.WebP", "d.tif", "e.TIFF", "f.bmp",
                                  "dir/g.Jpg", "h.heic", "i.HEIF"])
def test_is_photo_path_accepts(name):
    assert is_photo_path(name)


@pytest.mark.parametrize("name", ["a.gif", "b.avif", "c.txt", "jpg", "d.jpg.bak", "e", ".png.swp"])
def test_is_photo_path_rejects(name):
    assert not is_photo_path(name)
