"""Depth maps stored in phone photos: Android Dynamic Depth / GDepth JPEGs and iPhone HEIC depth images.

The files are built here from a known depth map, and the recovered metres are compared with it: the
JPEGs byte by byte (a JPEG, an XMP packet in an APP1 segment, the depth image appended or base64 in
the extended XMP), the HEICs box by box around two pictures pillow-heif encodes (heic_depth.py:
pillow-heif 1.9 writes no depth images itself), then read back through pillow-heif and libheif.
"""
from __future__ import annotations

import base64
import io
import json
import struct

import cv2
import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from bouncecomp.camera import Intrinsics
from bouncecomp.cli import app
from bouncecomp.config import CameraSettings, DepthSettings
from bouncecomp.depth import select_backend
from bouncecomp.depth import embedded
from bouncecomp.depth.embedded import (UnreadableDepth, google_range_to_metres, heif_depth_to_metres,
                                       read_embedded_depth)
from bouncecomp.errors import InputError

from conftest import plane_depth
from heic_depth import depth_sei, heic_with_depth

W, H = 160, 120
RDF = "http://www.w3.org/1999/02/22-rdf-syntax-ns#"


def _rgb(w=W, h=H) -> np.ndarray:
    rng = np.random.default_rng(0)
    img = np.zeros((h, w, 3), np.uint8)
    img[: h * 8 // 15] = (200, 190, 170)
    img[h * 8 // 15:] = (120, 90, 60)
    return np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)


def _jpeg(rgb: np.ndarray, orientation: int | None = None) -> bytes:
    buf = io.BytesIO()
    kwargs = {}
    if orientation is not None:
        exif = Image.Exif()
        exif[0x0112] = orientation
        kwargs["exif"] = exif.tobytes()
    Image.fromarray(rgb).save(buf, "JPEG", quality=92, **kwargs)
    return buf.getvalue()


def _with_app1(jpeg: bytes, *payloads: bytes) -> bytes:
    """The JPEG with APP1 segments inserted right after its SOI marker."""
    segs = b"".join(b"\xff\xe1" + struct.pack(">H", len(p) + 2) + p for p in payloads)
    return jpeg[:2] + segs + jpeg[2:]


def _xmp(description: str, ns: str) -> bytes:
    return (f'<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="{RDF}">'
            f'<rdf:Description rdf:about="" {ns}>{description}</rdf:Description></rdf:RDF></x:xmpmeta>').encode()


def _png16(samples: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", samples.astype(np.uint16))
    assert ok
    return buf.tobytes()


def _inverse_samples(z: np.ndarray, near: float, far: float, bits: int = 16) -> np.ndarray:
    """Google's RangeInverse quantisation: n = far (1 - near / z) / (far - near)."""
    n = far * (1 - near / z) / (far - near)
    return np.round(np.clip(n, 0, 1) * (2 ** bits - 1))


def _linear_samples(z: np.ndarray, near: float, far: float, bits: int = 8) -> np.ndarray:
    return np.round(np.clip((z - near) / (far - near), 0, 1) * (2 ** bits - 1))


def dynamic_depth_jpeg(rgb: np.ndarray, depth_item: bytes, depth_mime: str, depth_props: dict,
                       orientation: int | None = None, extra_item: bytes = b"") -> bytes:
    """A Dynamic Depth 1.0 JPEG: the primary, then the depth item, then (optionally) one more item.

    Items are written in the attribute spelling, the depth map's properties as child elements: a
    reader must take both of XMP's spellings."""
    ns = ('xmlns:Device="http://ns.google.com/photos/dd/1.0/device/" '
          'xmlns:Container="http://ns.google.com/photos/dd/1.0/container/" '
          'xmlns:Item="http://ns.google.com/photos/dd/1.0/item/" '
          'xmlns:Camera="http://ns.google.com/photos/dd/1.0/camera/" '
          'xmlns:Depth="http://ns.google.com/photos/dd/1.0/depthmap/"')
    items = ['<rdf:li rdf:parseType="Resource"><Container:Item Item:Mime="image/jpeg" Item:Semantic="Primary"/>'
             '</rdf:li>',
             f'<rdf:li rdf:parseType="Resource"><Container:Item Item:Mime="{depth_mime}" Item:Semantic="Depth" '
             f'Item:Length="{len(depth_item)}" Item:URI="android/depthmap"/></rdf:li>']
    if extra_item:
        items.append(f'<rdf:li rdf:parseType="Resource"><Container:Item Item:Mime="image/png" '
                     f'Item:Semantic="Confidence" Item:Length="{len(extra_item)}"/></rdf:li>')
    props = "".join(f"<Depth:{k}>{v}</Depth:{k}>" for k, v in {"DepthURI": "android/depthmap", **depth_props}.items())
    desc = (f'<Device:Container rdf:parseType="Resource"><Container:Directory><rdf:Seq>{"".join(items)}'
            f'</rdf:Seq></Container:Directory></Device:Container>'
            f'<Device:Cameras><rdf:Seq><rdf:li rdf:parseType="Resource"><Device:Camera rdf:parseType="Resource">'
            f'<Camera:DepthMap rdf:parseType="Resource">{props}</Camera:DepthMap></Device:Camera></rdf:li>'
            f'</rdf:Seq></Device:Cameras>')
    xmp = b"http://ns.adobe.com/xap/1.0/\x00" + _xmp(desc, ns)
    return _with_app1(_jpeg(rgb, orientation), xmp) + depth_item + extra_item


def gdepth_jpeg(rgb: np.ndarray, depth_item: bytes, props: dict, chunk: int) -> bytes:
    """The older GDepth form: properties in the XMP, the image base64 in the extended XMP, split in chunks."""
    ns = 'xmlns:GDepth="http://ns.google.com/photos/1.0/depthmap/" xmlns:xmpNote="http://ns.adobe.com/xmp/note/"'
    attrs = " ".join(f'GDepth:{k}="{v}"' for k, v in props.items())
    main = _xmp("", f'{ns} {attrs} xmpNote:HasExtendedXMP="0123456789ABCDEF0123456789ABCDEF"')
    ext = _xmp(f"<GDepth:Data>{base64.b64encode(depth_item).decode()}</GDepth:Data>", ns)
    head = b"http://ns.adobe.com/xmp/extension/\x00" + b"0123456789ABCDEF0123456789ABCDEF"
    chunks = [head + struct.pack(">II", len(ext), off) + ext[off:off + chunk] for off in range(0, len(ext), chunk)]
    return _with_app1(_jpeg(rgb), b"http://ns.adobe.com/xap/1.0/\x00" + main, *chunks[::-1])  # any order


def _room_depth(w=W, h=H) -> np.ndarray:
    """A level camera 1.5 m above a floor, a back wall at 6 m: metres, (h, w)."""
    return plane_depth(Intrinsics.from_fov(w, h, 60.0), (0.0, -1.0, 0.0), 1.5, far=6.0)


# ---------------------------------------------------------------------------
# Conversions
# ---------------------------------------------------------------------------
def test_google_range_formats_invert_their_quantisation():
    z = np.linspace(0.7, 7.5, 50)[None, :]
    for fmt, quant in (("RangeInverse", _inverse_samples), ("RangeLinear", _linear_samples)):
        n = quant(z, 0.5, 8.0, bits=16) / 65535
        back = google_range_to_metres(n, fmt, 0.5, 8.0)
        assert np.max(np.abs(back - z) / z) < 2e-4, fmt
    assert google_range_to_metres(np.array([[0.0, 1.0]]), "RangeInverse", 0.5, 8.0).tolist() == [[0.5, 8.0]]
    with pytest.raises(UnreadableDepth, match="format"):
        google_range_to_metres(z, "RangeCubic", 0.5, 8.0)
    with pytest.raises(UnreadableDepth, match="depth range"):
        google_range_to_metres(z, "RangeLinear", 8.0, 0.5)


def test_heif_depth_representations_convert_by_the_files_metadata():
    samples = np.array([[0, 51, 255]], np.uint8)
    n = samples / 255.0
    # Apple's: uniform disparity between d_min and d_max, in 1/m (values of a real iPhone file).
    z, kind, how = heif_depth_to_metres(samples, {"d_min": 1.498046875, "d_max": 4.3828125,
                                                  "representation_type": 1, "disparity_reference_view": 0})
    assert kind == "metric" and "1/m" in how
    np.testing.assert_allclose(z, 1 / (1.498046875 + n * (4.3828125 - 1.498046875)))
    z, kind, _ = heif_depth_to_metres(samples, {"z_near": 0.5, "z_far": 10.0, "representation_type": 0})
    np.testing.assert_allclose(z, 1 / (1 / 10.0 + n * (1 / 0.5 - 1 / 10.0)))
    assert kind == "metric" and z[0, 0] == pytest.approx(10.0) and z[0, 2] == pytest.approx(0.5)
    z, kind, _ = heif_depth_to_metres(samples.astype(np.uint16) * 257, {"z_near": 1.0, "z_far": 5.0,
                                                                        "representation_type": 2})
    np.testing.assert_allclose(z, 1 + n * 4)
    for meta in (None, {}, {"representation_type": 3, "nonlinear_representation_model_size": 12},
                 {"representation_type": 1}):
        z, kind, how = heif_depth_to_metres(samples, meta)
        assert kind == "relative" and "units unknown" in how
        assert np.isinf(z[0, 0]) and z[0, 1] == pytest.approx(5 * z[0, 2])  # disparity up to scale


def _disparity_heic(tmp_path, name="portrait.heic", size=(80, 60), subtype=None) -> tuple:
    """An iPhone-style portrait HEIC: 8-bit uniform disparity between d_min and d_max (1/m) of the room."""
    z_true = _room_depth(*size)
    d_min, d_max = 1 / 6.0, 1 / 0.9
    samples = np.round((1 / z_true - d_min) / (d_max - d_min) * 255).clip(0, 255).astype(np.uint8)
    sub = depth_sei(1, d_min=d_min, d_max=d_max) if subtype is None else subtype
    path = tmp_path / name
    path.write_bytes(heic_with_depth(_rgb(), samples, sub))
    return path, samples


def test_an_iphone_portrait_heic_depth_image_is_read_in_metres_and_resampled(tmp_path):
    path, _ = _disparity_heic(tmp_path)
    found = read_embedded_depth(path)
    assert found.kind == "metric" and "HEIF depth image 80x60" in found.source and "1/m" in found.source
    notes = []
    name, backend = select_backend(DepthSettings(), path, notes)
    assert name == "embedded" and any("depth from the photo file itself" in n for n in notes)
    dm = backend.estimate(_rgb(), Intrinsics.from_fov(W, H, 60.0), CameraSettings())
    assert dm.z.shape == (H, W) and dm.valid.all() and dm.kind == "metric" and dm.measured
    truth = _room_depth()
    # 8-bit disparity over 0.9..6 m and a 2x upsampling: within 5% but near the floor-wall corner.
    err = np.abs(dm.z - truth) / truth
    assert np.median(err) < 0.02 and np.percentile(err, 90) < 0.05


def test_heic_depth_in_metres_by_its_representation_type(tmp_path):
    z_true = _room_depth(80, 60)
    n = np.clip((z_true - 0.5) / (7.0 - 0.5), 0, 1)
    path = tmp_path / "z.heic"
    path.write_bytes(heic_with_depth(_rgb(), np.round(n * 255).astype(np.uint8), depth_sei(2, z_near=0.5, z_far=7.0)))
    found = read_embedded_depth(path)
    assert found.kind == "metric" and "uniform depth" in found.source
    assert np.max(np.abs(found.z - z_true)) < 2 * 6.5 / 255  # 8 bits over 0.5..7 m, HEVC at quality 100


def test_a_heic_depth_image_without_units_or_the_photos_shape_is_relative_or_unused(tmp_path):
    path, _ = _disparity_heic(tmp_path, subtype=b"")  # no depth representation info
    notes = []
    dm = select_backend(DepthSettings(), path, notes)[1].estimate(_rgb(), Intrinsics.from_fov(W, H, 60.0),
                                                                  CameraSettings())
    assert dm.kind == "relative" and not dm.measured and any("no stated units" in n for n in notes)
    assert np.median(dm.z[dm.valid]) == pytest.approx(3.0, rel=1e-3)

    path, _ = _disparity_heic(tmp_path, "turned.heic", size=(60, 80))  # portrait map, landscape photo
    notes = []
    assert select_backend(DepthSettings(backend="prior"), path, notes)[0] == "prior" and notes == []
    name, _ = select_backend(DepthSettings(), path, notes)
    assert name != "embedded" and any("not the photo's aspect ratio" in n and "estimated instead" in n
                                      for n in notes)


def test_a_heic_without_depth_uses_the_estimator(tmp_path):
    import pillow_heif

    path = tmp_path / "plain.heic"
    pillow_heif.from_bytes(mode="RGB", size=(W, H), data=_rgb().tobytes()).save(str(path), quality=90)
    assert read_embedded_depth(path) is None
    notes = []
    name, _ = select_backend(DepthSettings(), path, notes)
    assert name in ("learned", "prior") and notes == [f"depth backend auto -> {name}"]
    with pytest.raises(InputError, match="carries no depth map"):
        select_backend(DepthSettings(backend="embedded"), path)


# ---------------------------------------------------------------------------
# Android JPEGs
# ---------------------------------------------------------------------------
def test_dynamic_depth_16bit_range_inverse_is_read_in_metres(tmp_path):
    z_true = _room_depth()
    near, far = 0.5, 8.0
    item = _png16(_inverse_samples(z_true, near, far))
    confidence = _png16(np.full((H, W), 65535))
    path = tmp_path / "pixel.jpg"
    path.write_bytes(dynamic_depth_jpeg(_rgb(), item, "image/png", {
        "Format": "RangeInverse", "Near": near, "Far": far, "Units": "Meters", "MeasureType": "OpticalAxis"},
        extra_item=confidence))
    found = read_embedded_depth(path)
    assert found.kind == "metric" and not found.along_ray and found.valid.all()
    assert "Dynamic Depth RangeInverse" in found.source
    # One 16-bit step of RangeInverse at 6 m of an 0.5..8 m range is 0.1 mm.
    assert np.max(np.abs(found.z - z_true)) < 1e-3


def test_dynamic_depth_8bit_jpeg_item_range_linear_and_half_size(tmp_path):
    z_true = _room_depth(W // 2, H // 2)
    near, far = 1.0, 7.0
    ok, item = cv2.imencode(".jpg", _linear_samples(z_true, near, far).astype(np.uint8),
                            [cv2.IMWRITE_JPEG_QUALITY, 100])
    path = tmp_path / "pixel.jpg"
    path.write_bytes(dynamic_depth_jpeg(_rgb(), item.tobytes(), "image/jpeg",
                                        {"Format": "RangeLinear", "Near": near, "Far": far, "Units": "Meters"}))
    dm = select_backend(DepthSettings(), path)[1].estimate(_rgb(), Intrinsics.from_fov(W, H, 60.0),
                                                           CameraSettings())
    assert dm.z.shape == (H, W) and dm.kind == "metric"
    step = (far - near) / 255
    truth = _room_depth()
    err = np.abs(dm.z - truth)
    assert np.median(err) < 2 * step and np.percentile(err, 90) < 6 * step


def test_gdepth_in_extended_xmp_with_millimetres_and_ray_distance(tmp_path):
    z_true = _room_depth()
    K = Intrinsics.from_fov(W, H, 60.0)
    u = (np.arange(W) - K.cx) / K.fx
    v = (np.arange(H) - K.cy) / K.fy
    ray = z_true * np.sqrt(1 + u[None, :] ** 2 + v[:, None] ** 2)  # distance along the ray, metres
    near, far = 500.0, 9000.0  # millimetres
    item = _png16(_linear_samples(ray * 1000, near, far, bits=16))
    path = tmp_path / "gdepth.jpg"
    path.write_bytes(gdepth_jpeg(_rgb(), item, {"Format": "RangeLinear", "Near": near, "Far": far, "Units": "mm",
                                                "Mime": "image/png", "MeasureType": "OpticRay"}, chunk=20000))
    found = read_embedded_depth(path)
    assert found.kind == "metric" and found.along_ray and "GDepth RangeLinear" in found.source
    dm = embedded.EmbeddedDepthBackend(path, found).estimate(_rgb(), K, CameraSettings())
    assert np.max(np.abs(dm.z - z_true)) < 1e-3


def test_the_depth_map_turns_with_the_photos_exif_orientation(tmp_path):
    stored = np.tile(np.linspace(1.0, 5.0, W)[None, :], (H, 1))  # depth grows to the right of the stored pixels
    path = tmp_path / "turned.jpg"
    path.write_bytes(dynamic_depth_jpeg(_rgb(), _png16(_linear_samples(stored, 0.5, 6.0, bits=16)), "image/png",
                                        {"Format": "RangeLinear", "Near": 0.5, "Far": 6.0, "Units": "Meters"},
                                        orientation=6))
    found = read_embedded_depth(path)
    assert found.z.shape == (W, H)  # as the photo is shown: rotated 90 degrees clockwise
    np.testing.assert_allclose(found.z, np.rot90(stored, -1), atol=1e-3)
    assert found.z[0, 0] == pytest.approx(1.0, abs=1e-3) and found.z[-1, 0] == pytest.approx(5.0, abs=1e-3)


def test_units_none_is_relative_depth_with_a_note(tmp_path):
    path = tmp_path / "rel.jpg"
    # The room at an eighth of its size, in a range without unit.
    path.write_bytes(dynamic_depth_jpeg(_rgb(), _png16(_inverse_samples(_room_depth() / 8, 0.2, 1.0)), "image/png",
                                        {"Format": "RangeInverse", "Near": 0.2, "Far": 1.0, "Units": "None"}))
    notes = []
    dm = select_backend(DepthSettings(), path, notes)[1].estimate(_rgb(), Intrinsics.from_fov(W, H, 60.0),
                                                                  CameraSettings())
    assert dm.kind == "relative" and not dm.measured and any("no stated units" in n for n in notes)
    assert np.median(dm.z) == pytest.approx(3.0, rel=1e-3)
    ratio = dm.z / _room_depth()
    assert np.ptp(ratio) < 1e-2 * ratio.mean()  # the shape is the file's; only the scale is set by the rule


def test_a_jpeg_without_depth_xmp_has_no_depth(tmp_path):
    path = tmp_path / "plain.jpg"
    path.write_bytes(_with_app1(_jpeg(_rgb()), b"http://ns.adobe.com/xap/1.0/\x00" + _xmp("", 'xmlns:a="urn:a"')))
    assert read_embedded_depth(path) is None
    png = tmp_path / "plain.png"
    Image.fromarray(_rgb()).save(png)
    assert read_embedded_depth(png) is None


def test_an_unreadable_depth_item_falls_back_with_a_note(tmp_path):
    data = dynamic_depth_jpeg(_rgb(), _png16(_inverse_samples(_room_depth(), 0.5, 8.0)), "image/png",
                              {"Format": "RangeInverse", "Near": 0.5, "Far": 8.0, "Units": "Meters"})
    path = tmp_path / "cut.jpg"
    path.write_bytes(data[:-300])  # the end of the depth item lost: it no longer decodes
    notes = []
    name, _ = select_backend(DepthSettings(), path, notes)
    assert name in ("learned", "prior")
    assert any("carries a depth map, but" in n and "estimated instead" in n for n in notes)
    with pytest.raises(InputError, match="depth map cannot be used") as exc:
        select_backend(DepthSettings(backend="embedded"), path)
    assert str(path) in str(exc.value)
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(dynamic_depth_jpeg(_rgb(), _png16(np.zeros((H, W))), "image/png",
                                       {"Format": "RangeInverse", "Near": 0.5, "Units": "Meters"}))
    with pytest.raises(UnreadableDepth, match="numeric Far"):
        read_embedded_depth(bad)


# ---------------------------------------------------------------------------
# End to end
# ---------------------------------------------------------------------------
runner = CliRunner()
FAST = ["--resim", "off", "--duration", "0.3", "--fps", "10", "--no-video", "--no-frames", "--no-gif", "--no-strobe",
        "--json", "-q"]


@pytest.mark.parametrize("kind", ["jpeg", "heic"])
def test_cli_auto_uses_the_phones_depth_and_says_so(tmp_path, kind):
    if kind == "jpeg":
        path = tmp_path / "phone.jpg"
        path.write_bytes(dynamic_depth_jpeg(_rgb(), _png16(_inverse_samples(_room_depth(), 0.5, 8.0)), "image/png",
                                            {"Format": "RangeInverse", "Near": 0.5, "Far": 8.0, "Units": "Meters"}))
        stored, tol = "RangeInverse", 0.03
    else:
        path, _ = _disparity_heic(tmp_path, "phone.heic")
        stored, tol = "uniform disparity", 0.06  # 8-bit disparity at half the size
    r = runner.invoke(app, [str(path), "--out", str(tmp_path / "out"), "--fov", "60", "--no-calibrate", *FAST],
                      catch_exceptions=False)
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["depth_backend"] == "embedded"
    assert summary["depth_source"].startswith(f"embedded:{path}") and stored in summary["depth_source"]
    assert "depth backend auto -> embedded" in summary["notes"]
    traj = json.loads((tmp_path / "out" / "phone" / "trajectory.json").read_text())
    assert traj["depth_backend"] == "embedded" and traj["depth_source"] == summary["depth_source"]
    # The measured floor is the file's: 1.5 m below a level camera.
    assert traj["floor"]["offset"] == pytest.approx(1.5, abs=tol)


def test_cli_embedded_on_a_photo_without_depth_is_one_line_and_exit_2(tmp_path):
    path = tmp_path / "plain.jpg"
    path.write_bytes(_jpeg(_rgb()))
    r = runner.invoke(app, [str(path), "--out", str(tmp_path / "out"), "--depth-backend", "embedded", *FAST])
    assert r.exit_code == 2
    assert "carries no depth map" in r.output and str(path) in r.output and "Traceback" not in r.output
    assert not (tmp_path / "out").exists()


def test_cli_a_corrupt_heic_is_still_one_line_and_exit_2(tmp_path):
    import pillow_heif

    whole = tmp_path / "whole.heic"
    pillow_heif.from_bytes(mode="RGB", size=(W, H), data=_rgb().tobytes()).save(str(whole), quality=90)
    cut = tmp_path / "cut.heic"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    r = runner.invoke(app, [str(cut), "--out", str(tmp_path / "out"), *FAST])
    assert r.exit_code == 2 and "Traceback" not in r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(cut) in lines[0] and "corrupt" in lines[0], r.output
    assert not (tmp_path / "out").exists()
