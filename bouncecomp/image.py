"""Robust photo loading: any still photo a user is likely to have -> (H, W, 3) uint8 sRGB.

The first stage of the pipeline. It turns a path into plain data (a :class:`Photo`)
and every problem with the file into an :class:`~bouncecomp.errors.InputError`
that names the path and says what is wrong in one line, never a traceback.

What "robust" covers here:

- formats JPEG (and MPO, the multi-picture JPEG some cameras write), PNG, WebP,
  TIFF, BMP and HEIF/HEIC (phone photos, through pillow-heif); other formats Pillow
  could open (EPS runs Ghostscript, for one) are refused on purpose;
- EXIF orientation applied, so rows and columns are the ones the viewer shows;
- every colour mode -- grayscale, palette (with transparency), CMYK, 16-bit and
  float, alpha -- reduced to 8-bit RGB, alpha flattened onto white, an embedded
  ICC profile converted to sRGB, each conversion recorded in ``Photo.notes``;
- a truncated file is an error, not a silently grey-padded picture.

The intrinsics of the photo come from :func:`photo_intrinsics`, which applies
the order ``--focal-px`` > EXIF 35 mm-equivalent focal length > ``--fov``.
"""
from __future__ import annotations

import contextlib
import functools
import io
import math
import os
import stat
import struct
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import ExifTags, Image, ImageFile, ImageOps, UnidentifiedImageError

from .camera import Intrinsics
from .config import DEFAULT_FOV, CameraSettings
from .errors import InputError

try:  # littlecms is optional in Pillow builds; without it ICC profiles are ignored.
    from PIL import ImageCms
except ImportError:  # pragma: no cover - every wheel on PyPI ships it
    ImageCms = None  # type: ignore[assignment]
_CMS_ERRORS = (ImageCms.PyCMSError,) if ImageCms is not None else ()

__all__ = ["PHOTO_EXTENSIONS", "Photo", "is_photo_path", "load_photo", "photo_intrinsics", "working_copy"]

PHOTO_EXTENSIONS = frozenset({".jpg", ".jpeg", ".png", ".webp", ".tif", ".tiff", ".bmp", ".heic", ".heif"})
"""File name suffixes (lower case) that :func:`is_photo_path` accepts."""

FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
"""Diagonal of the 36 x 24 mm frame that defines a 35 mm-equivalent focal length (43.2666 mm)."""

MAX_PIXELS = 300_000_000
"""Largest photo accepted (width x height). 200 MP phone sensors exist; Pillow's own
guard (179 MP) would refuse them, so the loader applies this one instead."""

# Pillow plugins whose formats the product promises to read (the JPEG plugin also
# opens MPO files). Restricting Image.open to these also keeps Pillow from handing
# a hostile .eps to Ghostscript.
_PILLOW_FORMATS = ("JPEG", "PNG", "WEBP", "TIFF", "BMP", "HEIF")
_HEIF_BRANDS = ("heic", "heix", "heim", "heis", "hevc", "hevx", "mif1", "msf1")
"""ftyp brands of HEIF stills with HEVC pictures (what phones write); AVIF stays unsupported."""

# What Pillow's decoders raise on damaged data (plugins differ: the PNG plugin raises
# SyntaxError, TIFF raises TypeError / KeyError on broken IFDs, zlib errors leak out).
_DECODE_ERRORS = (OSError, SyntaxError, ValueError, TypeError, KeyError, IndexError,
                  EOFError, ArithmeticError, struct.error, zlib.error)

# Leading bytes of image formats, so that a file Pillow cannot identify can be told
# apart as "a damaged JPEG" versus "a GIF, which we do not read" versus "not an image".
_SUPPORTED_MAGIC = ((b"\xff\xd8\xff", "JPEG"), (b"\x89PNG\r\n\x1a\n", "PNG"),
                    (b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"), (b"II+\x00", "BigTIFF"),
                    (b"MM\x00+", "BigTIFF"), (b"BM", "BMP"))
_OTHER_MAGIC = ((b"GIF87a", "GIF"), (b"GIF89a", "GIF"), (b"%PDF", "PDF"), (b"8BPS", "PSD"),
                (b"%!PS", "PostScript"), (b"\x00\x00\x01\x00", "ICO"), (b"\xff\x0a", "JPEG XL"),
                (b"\x00\x00\x00\x0cJXL ", "JPEG XL"))


@dataclass(frozen=True, eq=False)  # eq=False: comparing arrays elementwise has no single truth value
class Photo:
    """A loaded photo, ready for the depth stage."""

    path: str
    """The path as the user gave it."""
    rgb: np.ndarray
    """(H, W, 3) uint8 sRGB, full resolution, EXIF orientation applied; read-only."""
    focal_35mm: float | None
    """EXIF FocalLengthIn35mmFilm in millimetres, or None when absent or not positive."""
    notes: tuple[str, ...] = ()
    """Human-readable facts for the log: conversions made, metadata ignored."""

    @property
    def width(self) -> int:
        """Columns of ``rgb`` in pixels."""
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        """Rows of ``rgb`` in pixels."""
        return int(self.rgb.shape[0])


def is_photo_path(path: str | os.PathLike) -> bool:
    """Whether ``path`` has a photo extension (.jpg .jpeg .png .webp .tif .tiff .bmp, any case).

    Judges the name only, for picking photos out of a folder; it does not open the file.
    """
    return Path(path).suffix.lower() in PHOTO_EXTENSIONS


def photo_pixels(path: str | os.PathLike) -> int | None:
    """Width times height of the photo at ``path`` from its header alone, or None when it cannot be read
    (``load_photo`` says why)."""
    try:
        with open(path, "rb") as fh:
            with Image.open(fh, formats=_formats_for(fh)) as im:
                return int(im.size[0]) * int(im.size[1])
    except Exception:  # noqa: BLE001 - any failure here is load_photo's to report, with its message
        return None


# ---------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------
def load_photo(path: str | os.PathLike) -> Photo:
    """Read a photo file into a :class:`Photo`.

    Raises :class:`InputError` (carrying ``path``) when the file is missing, a
    directory, empty, unreadable, not an image, of an unsupported format,
    truncated or corrupt, too small (a side under 2 pixels) or too large.
    """
    p = Path(path)
    _check_file(p, path)
    notes: list[str] = []
    with _strict_pillow(), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            # Not a with-statement: only open()'s own failure means "cannot read".
            fh = open(p, "rb")  # noqa: SIM115
        except PermissionError:
            raise InputError("cannot read the file (permission denied)", path=path) from None
        except OSError as exc:
            raise InputError(f"cannot read the file ({exc.strerror or exc})", path=path) from None
        with fh:
            im = _open_image(fh, path)
            _check_size(im.size, path)
            # Before the decode: counting TIFF pages re-reads the IFD, which would
            # undo the orientation TIFF's load() has applied.
            _note_frames(im, notes, path)
            # TIFF applies its orientation tag inside load() and then drops it, so it
            # has to be read now to be reported.
            tiff_orientation = _tiff_orientation(im, notes)
            _decode(im, path)
            # EXIF after the full decode: PNG's getexif() would otherwise trigger the
            # decode itself, outside the error handling. Before the transpose, which
            # rewrites the EXIF block.
            focal_35mm, orientation = _read_exif(im, notes)
            im = _apply_orientation(im, tiff_orientation or orientation, notes)
            mode = im.mode
            try:
                rgb = _to_rgb8(im, notes)
            except _DECODE_ERRORS + _CMS_ERRORS as exc:
                raise InputError(f"cannot convert colour mode {mode} to RGB ({_reason(exc)})", path=path) from None
    notes.extend(_warning_notes(caught))
    rgb = np.ascontiguousarray(rgb)
    # A frozen Photo should not have pixels that change under it; stages copy to edit.
    rgb.setflags(write=False)
    return Photo(path=str(path), rgb=rgb, focal_35mm=focal_35mm, notes=tuple(notes))


@contextlib.contextmanager
def _strict_pillow():
    """Pillow settings the loader needs, whatever another library set globally.

    ``LOAD_TRUNCATED_IMAGES`` True would pad a cut-off JPEG with grey instead of
    failing; ``MAX_IMAGE_PIXELS`` is replaced by our own check on the header size.
    The settings are module globals of Pillow, so this is not safe against other
    threads changing them at the same time (batch runs use processes).
    """
    saved = ImageFile.LOAD_TRUNCATED_IMAGES, Image.MAX_IMAGE_PIXELS
    ImageFile.LOAD_TRUNCATED_IMAGES = False
    Image.MAX_IMAGE_PIXELS = None
    try:
        yield
    finally:
        ImageFile.LOAD_TRUNCATED_IMAGES, Image.MAX_IMAGE_PIXELS = saved


def _check_file(p: Path, shown: str | os.PathLike) -> None:
    """The file-system checks, so that each failure gets its own plain message."""
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError("file not found", path=shown) from None
    except PermissionError:
        raise InputError("cannot read the file (permission denied)", path=shown) from None
    except NotADirectoryError:  # a path through a regular file, e.g. photo.jpg/x.png
        raise InputError("file not found", path=shown) from None
    except ValueError as exc:  # an embedded NUL byte
        raise InputError(f"invalid path ({exc})", path=shown) from None
    except OSError as exc:
        raise InputError(f"cannot read the file ({exc.strerror or exc})", path=shown) from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError("is a directory, not a photo", path=shown)
    if not stat.S_ISREG(st.st_mode):
        # A FIFO or device would block or stream forever inside the decoder.
        raise InputError("not a regular file", path=shown)
    if st.st_size == 0:
        raise InputError("file is empty", path=shown)


@functools.cache
def _register_heif() -> None:
    """Pillow's "HEIF" plugin, once a process (imported on the first HEIF file, not with this module).
    pillow-heif applies the file's rotation and mirror itself and leaves EXIF orientation at 1."""
    import pillow_heif

    pillow_heif.register_heif_opener()


def _formats_for(fh) -> tuple[str, ...]:
    """The Pillow formats to try on ``fh`` (at its start; left there). The HEIF plugin is registered, and
    tried, only for an ISO base media file (an ``ftyp`` box first), the only kind it opens: a JPEG or
    PNG does not pay its import (0.1 s). Without it, "HEIF" is left out of the list, where Pillow would
    fail on the missing plugin instead of saying that it cannot identify the file."""
    head = fh.read(12)
    fh.seek(0)
    if head[4:8] == b"ftyp":
        _register_heif()
        return _PILLOW_FORMATS
    return tuple(f for f in _PILLOW_FORMATS if f != "HEIF")


def _open_image(fh, shown) -> Image.Image:
    """Identify the file (header only) as one of the supported formats."""
    formats = _formats_for(fh)
    try:
        return Image.open(fh, formats=formats)
    except UnidentifiedImageError:
        fh.seek(0)
        raise InputError(_unidentified_reason(fh.read(16)), path=shown) from None
    except Image.DecompressionBombError as exc:  # pragma: no cover - guard disabled above
        raise InputError(f"image is too large ({exc})", path=shown) from None
    except _DECODE_ERRORS as exc:
        raise InputError(f"truncated or corrupt image ({_reason(exc)})", path=shown) from None


def _unidentified_reason(head: bytes) -> str:
    """Why Pillow could not identify a file, from its first bytes."""
    for magic, name in _SUPPORTED_MAGIC:
        if head.startswith(magic):
            return f"truncated or corrupt image (starts like a {name} file but its header cannot be read)"
    for magic, name in _OTHER_MAGIC:
        if head.startswith(magic):
            return (f"not an image Pillow can read ({name} is not a supported photo format; use JPEG, PNG, WebP, "
                    "TIFF, BMP or HEIC)")
    if head[4:8] == b"ftyp":
        brand = head[8:12].decode("ascii", "replace")
        if brand in _HEIF_BRANDS:
            return "truncated or corrupt image (starts like a HEIF/HEIC file but its header cannot be read)"
        kind = "AVIF" if brand.startswith("avi") else "ISO media"
        return (f"not an image Pillow can read ({kind} is not a supported photo format; convert it to JPEG, PNG "
                "or HEIC)")
    if head.startswith(b"RIFF") and head[8:12] == b"WEBP":
        return "truncated or corrupt image (starts like a WebP file but its header cannot be read)"
    return "not an image Pillow can read (unrecognised file contents)"


def _check_size(size: tuple[int, int], shown) -> None:
    """Refuse images no stage can work with, from the header, before decoding."""
    w, h = size
    if w < 2 or h < 2:
        # Depth, meshing and intrinsics all need at least a 2 x 2 pixel grid.
        raise InputError(f"image is too small ({w}x{h})", path=shown)
    if w * h > MAX_PIXELS:
        raise InputError(f"image is too large ({w}x{h}, {w * h / 1e6:.0f} megapixels; "
                         f"the limit is {MAX_PIXELS / 1e6:.0f})", path=shown)


def _decode(im: Image.Image, shown) -> None:
    """Force the full decode: Image.open only reads the header, damage shows up here."""
    try:
        im.load()
    except MemoryError:
        raise InputError(f"image is too large to decode in memory ({im.size[0]}x{im.size[1]})",
                         path=shown) from None
    except _DECODE_ERRORS as exc:
        raise InputError(f"truncated or corrupt image ({_reason(exc)})", path=shown) from None


def _note_frames(im: Image.Image, notes: list[str], shown) -> None:
    """Multi-page TIFF, animated WebP, MPO: the photo is the first frame."""
    try:
        # Counting frames walks every TIFF IFD, so damage past page one surfaces here.
        n_frames = getattr(im, "n_frames", 1)
        if n_frames > 1:
            im.seek(0)
    except _DECODE_ERRORS as exc:
        raise InputError(f"truncated or corrupt image ({_reason(exc)})", path=shown) from None
    if n_frames > 1:
        notes.append(f"used the first of {n_frames} frames")


def _reason(exc: BaseException) -> str:
    """One line from a Pillow exception, for the parentheses of an error message."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:200]


def _read_exif(im: Image.Image, notes: list[str]) -> tuple[float | None, int | None]:
    """(FocalLengthIn35mmFilm in mm or None, Orientation or None) from the photo's EXIF."""
    try:
        exif = im.getexif()
        exif_ifd = exif.get_ifd(ExifTags.IFD.Exif)
    except _DECODE_ERRORS as exc:
        # Broken metadata does not make the pixels unusable.
        notes.append(f"ignored unreadable EXIF data ({_reason(exc)})")
        return None, None
    orientation = exif.get(ExifTags.Base.Orientation)
    # The tag belongs in the Exif sub-IFD; some writers put it in IFD0.
    raw = exif_ifd.get(ExifTags.Base.FocalLengthIn35mmFilm, exif.get(ExifTags.Base.FocalLengthIn35mmFilm))
    focal = _as_float(raw)
    if raw is not None and (focal is None or not math.isfinite(focal) or focal <= 0):
        # 0 is the EXIF spelling of "unknown".
        notes.append(f"ignored EXIF FocalLengthIn35mmFilm = {raw!r}")
        focal = None
    elif focal is not None:
        notes.append(f"EXIF 35 mm-equivalent focal length {focal:g} mm")
    orientation = _as_int(orientation)
    return focal, orientation


def _tiff_orientation(im: Image.Image, notes: list[str]) -> int | None:
    """The Orientation tag of a TIFF's IFD, read before TIFF's load() consumes it."""
    tags = getattr(im, "tag_v2", None)
    if tags is None:
        return None
    try:
        return _as_int(tags.get(ExifTags.Base.Orientation))
    except _DECODE_ERRORS as exc:
        notes.append(f"ignored an unreadable TIFF orientation tag ({_reason(exc)})")
        return None


def _as_float(value) -> float | None:
    if isinstance(value, (tuple, list)):  # a malformed count > 1: take the first
        value = value[0] if value else None
    if value is None or isinstance(value, (bytes, str)):
        return None
    try:
        return float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None


def _as_int(value) -> int | None:
    f = _as_float(value)
    return int(f) if f is not None and math.isfinite(f) else None


def _apply_orientation(im: Image.Image, orientation: int | None, notes: list[str]) -> Image.Image:
    """Rotate / mirror so that row 0 is the top of the scene as the camera meant it."""
    if orientation in (2, 3, 4, 5, 6, 7, 8):
        notes.append(f"applied EXIF orientation {orientation}")
    elif orientation not in (None, 1):
        notes.append(f"ignored invalid EXIF orientation {orientation}")
    try:
        return ImageOps.exif_transpose(im)
    except _DECODE_ERRORS as exc:
        notes.append(f"could not apply EXIF orientation ({_reason(exc)}); used the stored pixel order")
        return im


# ---------------------------------------------------------------------------
# Colour
# ---------------------------------------------------------------------------
_GRAY16_MODES = ("I;16", "I;16L", "I;16B", "I;16N")


def _to_rgb8(im: Image.Image, notes: list[str]) -> np.ndarray:
    """Any Pillow mode -> (H, W, 3) uint8 sRGB; every lossy or colour step is noted."""
    mode = im.mode
    if mode in _GRAY16_MODES or mode in ("I", "F"):
        gray = _high_depth_gray_to_8bit(im, notes)
        notes.append(f"converted grayscale ({mode}) to RGB")
        return np.repeat(gray[:, :, None], 3, axis=2)
    if mode in ("1", "L"):
        notes.append("converted black-and-white to RGB" if mode == "1" else "converted grayscale to RGB")
        gray = np.asarray(im.convert("L"))
        return np.repeat(gray[:, :, None], 3, axis=2)

    has_alpha = mode in ("RGBA", "RGBa", "LA", "La", "PA") or "transparency" in im.info
    if mode == "CMYK":
        im = _cmyk_to_rgb(im, notes)
    elif mode == "P":
        notes.append("converted palette to RGB" + (" (palette has transparency)" if has_alpha else ""))
        im = im.convert("RGBA" if has_alpha else "RGB")
    elif mode in ("LA", "La"):
        notes.append("converted grayscale to RGB")
        im = im.convert("RGBA")
    elif mode == "LAB":
        im = _lab_to_rgb(im, notes)
    elif mode not in ("RGB", "RGBA"):
        # RGBX, RGBa (premultiplied), YCbCr, HSV, PA: Pillow's own conversions are exact enough.
        notes.append(f"converted {mode} to RGB")
        im = im.convert("RGBA" if has_alpha else "RGB")
    elif mode == "RGB" and has_alpha:
        # A PNG tRNS colour key: one RGB value means "transparent".
        im = im.convert("RGBA")
    if im.mode in ("RGB", "RGBA"):
        im = _icc_to_srgb(im, notes)

    arr = np.asarray(im)
    if arr.shape[2] == 4:
        return _flatten_alpha(arr, notes)
    return arr


def _high_depth_gray_to_8bit(im: Image.Image, notes: list[str]) -> np.ndarray:
    """16-bit, 32-bit integer or float grayscale -> (H, W) uint8 by value-range semantics.

    Full scale maps to 255 (65535 -> 255 for 16-bit), so a bright 16-bit photo is not
    clipped to white. Float images are taken as 0..1 when they fit in it.
    """
    mode = im.mode
    a = np.asarray(im).astype(np.float64)
    if mode == "F":
        finite = np.isfinite(a)
        if not finite.all():
            notes.append("replaced non-finite float pixels with black")
            a = np.where(finite, a, 0.0)
        top = float(a.max()) if a.size else 0.0
        if top <= 1.0:
            full = 1.0
        else:
            # No convention for float data beyond 1: stretch so the brightest pixel is white.
            full = top
            notes.append(f"float image exceeds 1.0 (max {top:g}); scaled by its maximum")
        notes.append("scaled float image to 8-bit")
    else:
        bits = _declared_bits(im)
        if mode in _GRAY16_MODES or bits == 16:
            full = 65535.0
            notes.append("scaled 16-bit image to 8-bit")
        elif bits is not None and 8 < bits < 16:
            full = float(2 ** bits - 1)
            notes.append(f"scaled {bits}-bit image to 8-bit")
        else:
            # 32-bit integer grayscale has no photographic full scale; use the data's.
            top = float(a.max()) if a.size else 0.0
            full = max(top, 1.0)
            notes.append(f"scaled 32-bit integer image to 8-bit by its maximum ({top:g})")
    if a.size and a.min() < 0:
        notes.append("clipped negative pixel values to black")
    return np.clip(np.rint(a * (255.0 / full)), 0, 255).astype(np.uint8)


def _declared_bits(im: Image.Image) -> int | None:
    """Bits per sample the file declares, where the Pillow mode hides it (mode "I")."""
    if im.format == "PNG":
        # Integer PNG samples are at most 16 bits; older Pillow gave 16-bit gray as "I".
        return 16
    tags = getattr(im, "tag_v2", None)
    if tags is not None:
        bps = tags.get(258)  # BitsPerSample
        if isinstance(bps, (tuple, list)):
            bps = bps[0] if bps else None
        if isinstance(bps, int):
            return bps
    return None


def _flatten_alpha(rgba: np.ndarray, notes: list[str]) -> np.ndarray:
    """(H, W, 4) uint8 straight alpha -> (H, W, 3) uint8 composited over white.

    White, not black: a cut-out product shot or a logo is meant to sit on a page.
    """
    alpha = rgba[:, :, 3:4]
    if alpha.min() == 255:
        notes.append("dropped an alpha channel that is fully opaque")
        return np.ascontiguousarray(rgba[:, :, :3])
    a = alpha.astype(np.float32) / 255.0
    out = rgba[:, :, :3].astype(np.float32) * a + 255.0 * (1.0 - a)
    share = float(np.mean(alpha < 255)) * 100.0
    notes.append(f"flattened alpha onto white ({share:.1f}% of pixels not fully opaque)")
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _srgb_profile():
    return ImageCms.createProfile("sRGB")


def _embedded_profile(im: Image.Image, notes: list[str], color_space: str):
    """(ImageCmsProfile, description) of the embedded ICC profile, or (None, None).

    ``color_space``: the ICC data colour space the pixels are in ("RGB", "CMYK");
    a profile for another space (a gray profile kept on an image since converted
    to RGB) does not describe these pixels and is skipped.
    """
    icc = im.info.get("icc_profile")
    if not icc:
        return None, None
    if ImageCms is None:  # pragma: no cover
        notes.append("ignored the embedded ICC profile (Pillow has no littlecms)")
        return None, None
    try:
        profile = ImageCms.ImageCmsProfile(io.BytesIO(icc))
        description = " ".join(ImageCms.getProfileDescription(profile).split()) or "unnamed"
    except _CMS_ERRORS + (OSError, ValueError, TypeError) as exc:
        notes.append(f"ignored an unreadable ICC profile ({_reason(exc)})")
        return None, None
    if profile.profile.xcolor_space.strip().upper() != color_space:
        return None, None
    return profile, description


def _icc_to_srgb(im: Image.Image, notes: list[str]) -> Image.Image:
    """Convert RGB(A) pixels from their embedded profile (Display P3, Adobe RGB, ...) to sRGB.

    Every later stage -- the depth network trained on sRGB renders, the ball's
    colours, the written frames -- assumes sRGB; a wide-gamut photo left as-is
    would look washed out in the output.
    """
    profile, description = _embedded_profile(im, notes, "RGB")
    if profile is None or "srgb" in description.lower():
        return im
    alpha = im.getchannel("A") if im.mode == "RGBA" else None
    try:
        rgb = ImageCms.profileToProfile(im.convert("RGB"), profile, _srgb_profile(), outputMode="RGB",
                                        renderingIntent=ImageCms.Intent.PERCEPTUAL)
    except _CMS_ERRORS + (OSError, ValueError) as exc:
        notes.append(f"kept colours as stored: ICC profile '{description}' could not be applied ({_reason(exc)})")
        return im
    notes.append(f"converted colours from ICC profile '{description}' to sRGB")
    if alpha is not None:
        rgb.putalpha(alpha)
    return rgb


def _cmyk_to_rgb(im: Image.Image, notes: list[str]) -> Image.Image:
    """CMYK -> RGB, through the embedded profile when there is one.

    Pillow's profile-less conversion is the naive 255 - C - K formula; with the
    print profile the file carries the colours come out as the designer saw them.
    """
    profile, description = _embedded_profile(im, notes, "CMYK")
    if profile is not None:
        try:
            rgb = ImageCms.profileToProfile(im, profile, _srgb_profile(), outputMode="RGB",
                                            renderingIntent=ImageCms.Intent.PERCEPTUAL)
            notes.append(f"converted CMYK to RGB (ICC profile '{description}' to sRGB)")
            return rgb
        except _CMS_ERRORS + (OSError, ValueError) as exc:
            notes.append(f"ICC profile '{description}' could not be applied ({_reason(exc)})")
    notes.append("converted CMYK to RGB")
    return im.convert("RGB")


def _lab_to_rgb(im: Image.Image, notes: list[str]) -> Image.Image:
    """CIELAB (TIFF) -> sRGB; Pillow's convert() has no LAB -> RGB path."""
    if ImageCms is None:  # pragma: no cover
        raise ValueError("CIELAB images need Pillow built with littlecms")
    notes.append("converted CIELAB to RGB")
    return ImageCms.profileToProfile(im, ImageCms.createProfile("LAB"), _srgb_profile(), outputMode="RGB")


def _warning_notes(caught) -> list[str]:
    """Pillow's warnings (corrupt EXIF, odd chunks) as notes instead of stderr noise."""
    seen: list[str] = []
    for w in caught:
        text = f"Pillow warning: {_reason(w.message)}"
        if text not in seen:
            seen.append(text)
    return seen[:5]


# ---------------------------------------------------------------------------
# Working resolution and intrinsics
# ---------------------------------------------------------------------------
def working_copy(rgb: np.ndarray, max_side: int = 4096) -> tuple[np.ndarray, float]:
    """Downscale ``rgb`` so its long side is at most ``max_side`` pixels.

    ``rgb``: (H, W, C) or (H, W) array. Returns ``(image, scale)`` where ``scale``
    = new long side / old long side; ``(rgb, 1.0)``, the same array, when it already
    fits. INTER_AREA averages the pixels each output pixel covers, so fine texture
    does not alias. Pair with ``Intrinsics.scaled(new_w, new_h)`` for the camera.
    """
    if max_side < 2:
        raise ValueError(f"max_side must be at least 2, got {max_side}")
    h, w = rgb.shape[:2]
    long_side = max(h, w)
    if long_side <= max_side:
        return rgb, 1.0
    scale = max_side / long_side
    # The long side lands on max_side exactly; the short side is rounded, and keeps the 2 pixels every
    # stage needs (a 3000x2 strip at 1920 would be 1 pixel tall).
    new_w = max_side if w == long_side else max(min(2, w), round(w * scale))
    new_h = max_side if h == long_side else max(min(2, h), round(h * scale))
    small = cv2.resize(np.ascontiguousarray(rgb), (new_w, new_h), interpolation=cv2.INTER_AREA)
    return small, scale


def photo_intrinsics(width: int, height: int, focal_35mm: float | None,
                     camera: CameraSettings) -> Intrinsics:
    """Intrinsics of the full ``width`` x ``height`` photo (pixels).

    Order: ``camera.focal_px`` (pixels, source "focal-px") > EXIF 35 mm-equivalent
    focal length ``focal_35mm`` (mm, source "exif") > ``camera.fov`` (horizontal
    degrees, source "fov"). A 35 mm-equivalent focal length is defined on the
    diagonal (CIPA DC-008), so f_px = f_35 * diagonal_px / 43.2666 mm whatever the
    aspect ratio or orientation of the photo.
    """
    if camera.focal_px is not None:
        f = float(camera.focal_px)
        if not (math.isfinite(f) and f > 0):
            raise InputError(f"focal length in pixels must be a positive number, got {camera.focal_px}")
        return Intrinsics.from_focal(width, height, f, source="focal-px")
    if focal_35mm is not None and math.isfinite(focal_35mm) and focal_35mm > 0:
        f = focal_35mm * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM
        return Intrinsics.from_focal(width, height, f, source="exif")
    try:
        return Intrinsics.from_fov(width, height, DEFAULT_FOV if camera.fov is None else camera.fov, source="fov")
    except ValueError as exc:
        raise InputError(str(exc)) from None
