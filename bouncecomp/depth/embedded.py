"""The ``embedded`` depth backend: the depth map a phone stored inside the photo file itself.

``--depth-backend auto`` picks it for a photo whose file carries a readable depth map
(``base.select_backend``); a file that carries one which cannot be used falls back to the
estimator with a note. Two containers are read:

**HEIC/HEIF** (an iPhone portrait photo): libheif's depth image of the primary image, through
pillow-heif (``info["depth_images"]``: the pixels, usually 8-bit, and the ISO/IEC 23008-2
depth representation info as ``info["metadata"]``). With ``n`` the sample over its full scale
(0..1):

- ``representation_type`` 0, uniform inverse depth, with ``z_near``/``z_far``:
  1/z = 1/z_far + n (1/z_near - 1/z_far); metres.
- 2, uniform depth, with ``z_near``/``z_far``: z = z_near + n (z_far - z_near); metres.
- 1, uniform disparity, with ``d_min``/``d_max``: d = d_min + n (d_max - d_min) and z = 1/d.
  The standard leaves the unit of d to the writer; Apple writes its disparity in 1/m (what
  AVDepthData calls disparity), so z is taken in metres. That is our reading of Apple's files,
  not something the file states.
- anything else (non-uniform disparity, whose model pillow-heif does not expose, or a map
  without its metadata): the units cannot be known. The samples are taken as disparity up to
  scale (Apple's maps are disparity: bright is near), a note says so, and the map is
  ``relative``: scaled so that its median is ``hf.RELATIVE_MEDIAN_DEPTH`` and then by the
  geometry's scale rule, like any relative estimate.

pillow-heif 1.9 reads depth images but cannot write them; the tests assemble such HEICs box by
box around pictures pillow-heif encodes (tests/heic_depth.py) and read them back through libheif.

**JPEG with Google's depth XMP** (Android):

- Dynamic Depth 1.0: the XMP's ``Device:Container`` directory lists the items appended after the
  primary JPEG, in order, each with ``Item:Mime`` and ``Item:Length`` (``Item:Padding`` after
  it); the ``Depth:DepthMap`` of a camera gives ``Depth:Format``, ``Depth:Near``, ``Depth:Far``,
  ``Depth:Units`` (``Meters``; ``None`` means relative), ``Depth:MeasureType`` and which item holds
  the map (``Depth:DepthURI`` naming an ``Item:URI``, else the item whose ``Item:Semantic`` is ``Depth``).
- the older GDepth form: ``GDepth:Format``/``Near``/``Far``/``Mime``/``Units`` in the XMP and
  the image base64-encoded in ``GDepth:Data``, in the extended XMP (APP1 chunks reassembled by
  offset).

With ``n`` the normalised 8/16-bit sample: RangeLinear d = near + n (far - near); RangeInverse
d = far near / (far - n (far - near)). ``MeasureType`` ``OpticRay`` (distance along the ray) is
turned into depth along +z with the photo's intrinsics. The map is taken to share the primary
image's stored pixel order, so the JPEG's EXIF orientation is applied to it as to the photo.

Either way the map is resampled to the processed photo (``file.resize_depth``) with its valid
mask; a map whose aspect ratio is not the photo's (a rotation the file does not state) is not
used.
"""
from __future__ import annotations

import base64
import binascii
import math
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from ..camera import Intrinsics
from ..config import CameraSettings, DepthSettings
from ..errors import InputError
from .base import DepthMap, register
from .file import fill_invalid, resize_depth, valid_depth

NS_GDEPTH = "http://ns.google.com/photos/1.0/depthmap/"
NS_CONTAINER = "http://ns.google.com/photos/dd/1.0/container/"
NS_ITEM = "http://ns.google.com/photos/dd/1.0/item/"
NS_DEPTH = "http://ns.google.com/photos/dd/1.0/depthmap/"
_XMP_HEAD = b"http://ns.adobe.com/xap/1.0/\x00"
_XMP_EXT_HEAD = b"http://ns.adobe.com/xmp/extension/\x00"
MAX_XMP_BYTES = 64 << 20
"""Largest (extended) XMP read: a GDepth map of a 50 MP photo, base64, is well below this."""
ASPECT_TOLERANCE = 0.02
"""Relative difference of aspect ratios beyond which a depth map is not the photo's."""


class UnreadableDepth(ValueError):
    """The file carries a depth map that cannot be used; the message says why, in a few words."""


@dataclass(frozen=True)
class EmbeddedDepth:
    """A depth map read from a photo file, at its own resolution."""

    z: np.ndarray
    """(h, w) float32: metres when ``kind`` is "metric", else depth in unknown units; invalid pixels filled."""
    valid: np.ndarray
    """(h, w) bool."""
    kind: str
    """"metric" or "relative"."""
    along_ray: bool
    """True when ``z`` is distance along each pixel's ray (Dynamic Depth's OpticRay), not along +z."""
    source: str
    """What was read and how it was converted, for depth_source."""
    notes: tuple[str, ...] = ()


# ---------------------------------------------------------------------------
# Conversions (pure functions of the samples and the file's numbers)
# ---------------------------------------------------------------------------
def normalised(samples: np.ndarray) -> np.ndarray:
    """(h, w) uint8 / uint16 samples (or (h, w, c): the first channel) -> (h, w) float64 in 0..1 of full scale."""
    a = np.asarray(samples)
    if a.ndim == 3:
        a = a[..., 0]
    if a.ndim != 2:
        raise UnreadableDepth(f"depth image has shape {a.shape}")
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    if a.dtype == np.uint16:
        return a.astype(np.float64) / 65535.0
    raise UnreadableDepth(f"depth image of {a.dtype}; expected 8- or 16-bit samples")


def google_range_to_metres(n: np.ndarray, fmt: str, near: float, far: float) -> np.ndarray:
    """Normalised samples (h, w) -> (h, w) depth in the units of near/far, by Google's depth formats.

    RangeLinear: d = near + n (far - near). RangeInverse: d = far near / (far - n (far - near)).
    """
    if not (math.isfinite(near) and math.isfinite(far) and 0 <= near < far):
        raise UnreadableDepth(f"near {near:g} and far {far:g} are not a depth range")
    if fmt == "RangeLinear":
        return near + n * (far - near)
    if fmt == "RangeInverse":
        if near <= 0:
            raise UnreadableDepth("RangeInverse needs a positive near")
        return far * near / (far - n * (far - near))
    raise UnreadableDepth(f"unknown depth format {fmt!r} (expected RangeInverse or RangeLinear)")


def heif_depth_to_metres(samples: np.ndarray, metadata: Optional[dict]) -> tuple[np.ndarray, str, str]:
    """A HEIF depth image's samples and its depth representation info -> ((h, w) float64 depth, kind, how).

    The rules are the module docstring's; ``how`` says which one ran (for depth_source and notes).
    """
    n = normalised(samples)
    meta = metadata or {}
    rep = meta.get("representation_type")

    def num(key):
        v = meta.get(key)
        return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None

    z_near, z_far, d_min, d_max = num("z_near"), num("z_far"), num("d_min"), num("d_max")
    with np.errstate(divide="ignore", invalid="ignore"):
        if rep == 0 and z_near and z_far and 0 < z_near < z_far:
            return 1.0 / (1.0 / z_far + n * (1.0 / z_near - 1.0 / z_far)), "metric", \
                f"uniform inverse depth, z {z_near:g}..{z_far:g} m"
        if rep == 2 and z_near is not None and z_far is not None and 0 <= z_near < z_far:
            return z_near + n * (z_far - z_near), "metric", f"uniform depth, z {z_near:g}..{z_far:g} m"
        if rep == 1 and d_min is not None and d_max is not None and 0 <= d_min < d_max:
            return 1.0 / (d_min + n * (d_max - d_min)), "metric", \
                f"uniform disparity {d_min:g}..{d_max:g} taken as 1/m (Apple's unit), z = 1/d"
        why = "no depth representation info" if not meta else f"representation type {rep} without its range"
        return 1.0 / n, "relative", f"{why}: units unknown, samples taken as disparity up to scale"


# ---------------------------------------------------------------------------
# HEIC
# ---------------------------------------------------------------------------
def _heif_depth(path: Path) -> Optional[EmbeddedDepth]:
    import pillow_heif

    try:
        heif = pillow_heif.open_heif(str(path))
        images = list(heif.info.get("depth_images") or [])
    except Exception:  # noqa: BLE001 - a damaged container is the photo loader's error to report
        return None
    if not images:
        return None
    image = images[0]
    try:
        samples = np.asarray(image)
    except Exception as exc:  # noqa: BLE001 - libheif's decode errors are plain RuntimeErrors or worse
        raise UnreadableDepth(f"its depth image cannot be decoded ({' '.join(str(exc).split())[:120]})") from None
    z, kind, how = heif_depth_to_metres(samples, (getattr(image, "info", None) or {}).get("metadata"))
    return _finish(z, kind, False, f"HEIF depth image {samples.shape[1]}x{samples.shape[0]}, {how}",
                   (heif.size[0], heif.size[1]))


# ---------------------------------------------------------------------------
# JPEG (Dynamic Depth 1.0, GDepth)
# ---------------------------------------------------------------------------
def jpeg_app1_segments(data: bytes) -> list[bytes]:
    """The payloads of a JPEG's APP1 segments, up to the start of scan (where the headers end)."""
    out, pos = [], 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            break
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            pos += 2
            continue
        if marker in (0xDA, 0xD9):  # start of scan / end of image: no more headers
            break
        (length,) = struct.unpack(">H", data[pos + 2:pos + 4])
        if length < 2:
            break
        if marker == 0xE1:
            out.append(data[pos + 4:pos + 2 + length])
        pos += 2 + length
    return out


def _xmp_packets(segments: list[bytes]) -> tuple[Optional[bytes], Optional[bytes]]:
    """(standard XMP, reassembled extended XMP) from APP1 payloads; either may be None."""
    main, chunks, total = None, {}, 0
    for seg in segments:
        if seg.startswith(_XMP_HEAD) and main is None:
            main = seg[len(_XMP_HEAD):]
        elif seg.startswith(_XMP_EXT_HEAD):
            body = seg[len(_XMP_EXT_HEAD):]
            if len(body) < 40:
                continue
            # 32-byte GUID (the MD5 of the whole extension), full length, this chunk's offset.
            total, offset = struct.unpack(">II", body[32:40])
            chunks[offset] = body[40:]
    extended = None
    if chunks and 0 < total <= MAX_XMP_BYTES:
        buf = bytearray(total)
        for offset, chunk in chunks.items():
            buf[offset:offset + len(chunk)] = chunk[:max(0, total - offset)]
        extended = bytes(buf)
    return main, extended


def _parse_xml(packet: Optional[bytes]) -> Optional[ET.Element]:
    if not packet:
        return None
    text = packet.strip(b"\x00 \t\r\n")
    try:
        return ET.fromstring(text)
    except ET.ParseError:
        # The packet wrapper (<?xpacket ...?>) around x:xmpmeta is fine for ElementTree; trailing
        # padding after the closing tag is not: cut at the end of x:xmpmeta.
        end = text.rfind(b"</x:xmpmeta>")
        if end < 0:
            raise UnreadableDepth("its XMP is not well-formed XML") from None
        try:
            return ET.fromstring(text[:end + len(b"</x:xmpmeta>")])
        except ET.ParseError:
            raise UnreadableDepth("its XMP is not well-formed XML") from None


def _props(el: ET.Element, ns: str) -> dict[str, str]:
    """An element's properties in namespace ``ns``: its attributes and its text-only children (both XMP spellings)."""
    out = {}
    for key, value in el.attrib.items():
        if key.startswith("{" + ns + "}"):
            out[key[len(ns) + 2:]] = value
    for child in el:
        if child.tag.startswith("{" + ns + "}") and len(child) == 0:
            out[child.tag[len(ns) + 2:]] = (child.text or "").strip()
    return out


def _all_props(roots, ns: str) -> dict[str, str]:
    merged: dict[str, str] = {}
    for root in roots:
        if root is not None:
            for el in root.iter():
                merged.update(_props(el, ns))
    return merged


def _float(props: dict, key: str) -> float:
    try:
        return float(props[key])
    except (KeyError, ValueError):
        raise UnreadableDepth(f"its depth metadata has no numeric {key}") from None


def _decode_depth_image(blob: bytes, mime: str) -> np.ndarray:
    if not blob:
        raise UnreadableDepth("its depth image is empty")
    samples = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED)
    if samples is None:
        raise UnreadableDepth(f"its depth image ({mime or 'no MIME type'}) cannot be decoded")
    return samples


def _convert_google(samples: np.ndarray, props: dict, form: str, units_key_default: str) -> tuple:
    fmt = props.get("Format", "")
    near, far = _float(props, "Near"), _float(props, "Far")
    units = props.get("Units", units_key_default).strip()
    z = google_range_to_metres(normalised(samples), fmt, near, far)
    low = units.lower()
    if low in ("meters", "metres", "meter", "m"):
        kind, unit = "metric", "m"
    elif low in ("millimeters", "millimetres", "mm"):
        z, kind, unit = z * 0.001, "metric", "mm"
    else:  # Dynamic Depth's "None": a range without a unit
        kind, unit = "relative", f"units {units!r}"
    how = f"{form} {fmt}, near {near:g} far {far:g} ({unit})"
    return z, kind, how


def _dynamic_depth(data: bytes, roots, container: ET.Element) -> tuple:
    items = []
    for el in container.iter("{%s}Item" % NS_CONTAINER):
        items.append(_props(el, NS_ITEM))
    if not items:
        raise UnreadableDepth("its Dynamic Depth directory lists no items")
    depth = _all_props(roots, NS_DEPTH)
    # The spec spells them Depth:DepthURI and Item:URI; writers vary the case (and DataURI is seen).
    want = next((v for k, v in depth.items() if k.lower() == "depthuri"), None)

    def uri(it):
        return next((v for k, v in it.items() if k.lower() in ("uri", "datauri")), None)

    pick = next((i for i, it in enumerate(items) if want and uri(it) == want), None)
    if pick is None:
        pick = next((i for i, it in enumerate(items) if it.get("Semantic", "").lower() == "depth"), None)
    if pick is None or pick == 0:
        raise UnreadableDepth("its Dynamic Depth directory names no depth item")

    def size(it):
        try:
            return int(it.get("Length", "0")) + int(it.get("Padding", "0") or 0)
        except ValueError:
            raise UnreadableDepth("an item of its Dynamic Depth directory has no integer Length") from None

    # The items after the primary are appended in the directory's order and end the file.
    tail = [size(it) for it in items[1:]]
    start = len(data) - sum(tail) + sum(tail[:pick - 1])
    length = int(items[pick].get("Length", "0"))
    if sum(tail) > len(data) or start < 0 or length <= 0:
        raise UnreadableDepth("its depth item lies outside the file (truncated?)")
    mime = items[pick].get("Mime", "")
    samples = _decode_depth_image(data[start:start + length], mime)
    z, kind, how = _convert_google(samples, depth, "Dynamic Depth", "None")
    along_ray = depth.get("MeasureType", "OpticalAxis") == "OpticRay"
    return samples, z, kind, how, along_ray


def _gdepth(roots) -> Optional[tuple]:
    props = _all_props(roots, NS_GDEPTH)
    if not props:
        return None
    if not props.get("Data"):
        raise UnreadableDepth("its GDepth metadata has no depth data (GDepth:Data)")
    try:
        blob = base64.b64decode("".join(props["Data"].split()), validate=True)
    except (binascii.Error, ValueError):
        raise UnreadableDepth("its GDepth:Data is not base64") from None
    samples = _decode_depth_image(blob, props.get("Mime", ""))
    z, kind, how = _convert_google(samples, props, "GDepth", "m")
    return samples, z, kind, how, props.get("MeasureType", "OpticalAxis") == "OpticRay"


def _jpeg_depth(path: Path, data: bytes) -> Optional[EmbeddedDepth]:
    main, extended = _xmp_packets(jpeg_app1_segments(data))
    if main is None and extended is None:
        return None
    if b"ns.google.com/photos" not in (main or b"") + (extended or b""):
        return None  # XMP, but none of Google's depth namespaces: no depth here
    roots = [_parse_xml(main), _parse_xml(extended)]
    container = next((el for r in roots if r is not None for el in r.iter("{%s}Directory" % NS_CONTAINER)), None)
    if container is not None:
        found = _dynamic_depth(data, roots, container)
    else:
        found = _gdepth(roots)
        if found is None:
            return None
    samples, z, kind, how, along_ray = found
    z = _oriented(z, _exif_orientation(path))
    return _finish(z, kind, along_ray, f"{how}, {samples.shape[1]}x{samples.shape[0]}", _jpeg_size(path))


def _exif_orientation(path: Path) -> int:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return int(im.getexif().get(0x0112, 1) or 1)
    except Exception:  # noqa: BLE001 - the photo loader has already read this file; unreadable EXIF: as stored
        return 1


def _jpeg_size(path: Path) -> tuple[int, int]:
    """The photo's (width, height) as the loader shows it: after its EXIF orientation."""
    from PIL import Image

    with Image.open(path) as im:
        w, h = im.size
        if int(im.getexif().get(0x0112, 1) or 1) in (5, 6, 7, 8):
            w, h = h, w
    return w, h


def _oriented(z: np.ndarray, orientation: int) -> np.ndarray:
    """Apply EXIF orientation 1..8 to a 2-D array, as Pillow's exif_transpose does to the photo."""
    ops = {2: lambda a: a[:, ::-1], 3: lambda a: a[::-1, ::-1], 4: lambda a: a[::-1],
           5: lambda a: a.T, 6: lambda a: np.rot90(a, -1), 7: lambda a: a[::-1, ::-1].T,
           8: lambda a: np.rot90(a, 1)}
    op = ops.get(orientation)
    return np.ascontiguousarray(op(z)) if op else z


# ---------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------
def _finish(z: np.ndarray, kind: str, along_ray: bool, how: str, photo_size: tuple[int, int]) -> EmbeddedDepth:
    with np.errstate(over="ignore", invalid="ignore"):
        z = np.asarray(z, dtype=np.float64).astype(np.float32)
    valid = valid_depth(z)
    if not valid.any():
        raise UnreadableDepth("its depth map holds no valid depth")
    h, w = z.shape
    pw, ph = photo_size
    if abs((w / h) / (pw / ph) - 1.0) > ASPECT_TOLERANCE:
        raise UnreadableDepth(f"its depth map is {w}x{h}, not the photo's aspect ratio ({pw}x{ph})")
    notes = () if kind == "metric" else (f"the photo's depth map has no stated units ({how}); used as relative "
                                         "depth",)
    return EmbeddedDepth(fill_invalid(z, valid), valid, kind, along_ray, how, notes)


def read_embedded_depth(path: str | Path) -> Optional[EmbeddedDepth]:
    """The depth map stored in a photo file, or None when the file carries none.

    Raises UnreadableDepth when the file carries a depth map that cannot be used (its image will
    not decode, its metadata is incomplete, it does not fit the photo) and InputError when the file
    cannot be read at all.
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(16)
            if head.startswith(b"\xff\xd8\xff"):
                return _jpeg_depth(path, head + fh.read())
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror or exc})", path=path) from None
    if head[4:8] == b"ftyp":
        return _heif_depth(path)
    return None


def depth_along_z(z: np.ndarray, K: Intrinsics) -> np.ndarray:
    """(H, W) distance along each pixel's ray -> (H, W) depth along +z: r / |(x/z, y/z, 1)|."""
    u = (np.arange(K.width) - K.cx) / K.fx
    v = (np.arange(K.height) - K.cy) / K.fy
    return (z / np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2)).astype(np.float32)


# ---------------------------------------------------------------------------
# The backend
# ---------------------------------------------------------------------------
class EmbeddedDepthBackend:
    """The photo file's own depth map, fitted to the processed photo."""

    name = "embedded"

    def __init__(self, path: str | Path, found: EmbeddedDepth):
        self.path = Path(path)
        self.found = found

    def estimate(self, rgb: np.ndarray, K: Intrinsics, camera: CameraSettings) -> DepthMap:
        """(H, W, 3) uint8 -> DepthMap (H, W): the stored map resampled to the photo; metric maps are measured."""
        from .hf import RELATIVE_MEDIAN_DEPTH

        height, width = rgb.shape[:2]
        z, valid = self.found.z, self.found.valid
        if z.shape != (height, width):
            z, valid = resize_depth(z, valid, width, height)
        if self.found.along_ray:
            z = depth_along_z(z, K)
        source = f"embedded:{self.path} ({self.found.source})"
        if self.found.kind == "relative":
            # The hf backend's rule for depth known up to scale: the median of the valid pixels at a
            # typical indoor distance; the geometry's --scale rule then sets the metres.
            z = (z * (RELATIVE_MEDIAN_DEPTH / float(np.median(z[valid])))).astype(np.float32)
            source += f", relative: scaled to a median of {RELATIVE_MEDIAN_DEPTH:g} m"
        return DepthMap(z=z, valid=valid, kind=self.found.kind, source=source,
                        measured=self.found.kind == "metric")


def photo_depth_backend(photo_path: str | Path, *, required: bool, notes: list[str]
                        ) -> Optional[EmbeddedDepthBackend]:
    """The backend of a photo's own depth map, or None (with a note if it had one that cannot be used).

    ``required`` (``--depth-backend embedded``): a photo without a usable depth map is an InputError.
    """
    try:
        found = read_embedded_depth(photo_path)
    except UnreadableDepth as exc:
        if required:
            raise InputError(f"its depth map cannot be used: {exc}", path=photo_path) from None
        notes.append(f"the photo carries a depth map, but {exc}; depth is estimated instead")
        return None
    if found is None:
        if required:
            raise InputError("carries no depth map (an iPhone portrait HEIC or an Android Dynamic Depth JPEG "
                             "does); use another --depth-backend", path=photo_path)
        return None
    notes.append(f"depth from the photo file itself: {found.source}")
    notes.extend(found.notes)
    return EmbeddedDepthBackend(photo_path, found)


@register("embedded")
def make_embedded_backend(settings: DepthSettings) -> EmbeddedDepthBackend:
    # The map lives in the photo, which DepthSettings does not name: select_backend builds this
    # backend from the photo; reaching the factory means a caller had no photo to give.
    raise InputError("the embedded depth backend reads the depth map stored in the photo; it needs the photo "
                     "(use it for a shot, or choose another --depth-backend)")
