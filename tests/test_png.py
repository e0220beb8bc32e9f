"""The PNG encoder of the frame sequences (export/png.py): standard files, exact pixels, fixed bytes."""
from __future__ import annotations

import io
import struct
import threading
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

from bouncecomp.errors import ShotError
from bouncecomp.export.png import BACKGROUND_LEVEL, BAND, PngSequence, encode_png


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, at = [], 8
    while at < len(data):
        (n,) = struct.unpack(">I", data[at:at + 4])
        tag, body = data[at + 4:at + 8], data[at + 8:at + 8 + n]
        (crc,) = struct.unpack(">I", data[at + 8 + n:at + 12 + n])
        assert crc == zlib.crc32(body, zlib.crc32(tag)), tag
        out.append((tag, body))
        at += 12 + n
    return out


def _decoded(data: bytes) -> np.ndarray:
    """The pixels as Pillow reads them (RGB order; 16-bit gray as uint16), after checking the stream by hand."""
    chunks = _chunks(data)
    assert [t for t, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
    zlib.decompress(chunks[1][1])  # raises on a bad deflate stream or Adler-32
    return np.asarray(Image.open(io.BytesIO(data)))


def _image(rng, h, w, channels, dtype):
    top = 255 if dtype == np.uint8 else 65535
    shape = (h, w) if channels is None else (h, w, channels)
    return rng.integers(0, top + 1, shape).astype(dtype)


@pytest.mark.parametrize("channels", [None, 3, 4])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("size", [(1, 1), (BAND + 1, 7), (37, 5)])
def test_a_single_image_decodes_to_its_pixels(channels, dtype, size):
    img = _image(np.random.default_rng(1), *size, channels, dtype)
    data = encode_png(img)
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if channels:
        back = cv2.cvtColor(back, cv2.COLOR_BGRA2RGBA if channels == 4 else cv2.COLOR_BGR2RGB).reshape(img.shape)
    assert back.dtype == img.dtype and np.array_equal(back, img)
    if dtype == np.uint8 or channels is None:  # what Pillow reads without converting
        assert np.array_equal(_decoded(data).reshape(img.shape), img)


def test_gray_with_alpha_is_colour_type_4():
    img = _image(np.random.default_rng(2), 9, 6, 2, np.uint8)
    data = encode_png(img)
    assert _chunks(data)[0][1][9] == 4
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(data)).convert("LA")), img)


def _frames(background, rng):
    """Frames of a sequence: the background, one change in a band, one across band edges and the last rows,
    one at the very first row, and one wholly different."""
    h, w = background.shape[:2]
    frames = [background.copy()]
    for rows in [(BAND + 3, BAND + 5), (BAND - 1, 2 * BAND + 1), (h - 2, h), (0, 1)]:
        f = background.copy()
        f[rows[0]:rows[1], w // 3:w // 2] = rng.integers(0, 256, f[rows[0]:rows[1], w // 3:w // 2].shape)
        frames.append(f)
    frames.append(_image(rng, h, w, None if background.ndim == 2 else background.shape[2], background.dtype))
    return frames


@pytest.mark.parametrize("channels,dtype", [(3, np.uint8), (4, np.uint16), (None, np.uint8)])
def test_a_sequence_keeps_every_pixel_of_every_frame(channels, dtype):
    rng = np.random.default_rng(3)
    background = _image(rng, 3 * BAND + 5, 40, channels, dtype)
    seq = PngSequence(background)
    for frame in _frames(background, rng):
        data = seq.encode(frame)
        back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if channels:
            back = cv2.cvtColor(back, cv2.COLOR_BGRA2RGBA if channels == 4 else cv2.COLOR_BGR2RGB)
        assert np.array_equal(back, frame)
        if dtype == np.uint8:
            assert np.array_equal(_decoded(data), frame)


def test_the_background_itself_is_its_own_png_and_costs_no_new_band():
    rng = np.random.default_rng(4)
    background = _image(rng, 2 * BAND + 3, 30, 3, np.uint8)
    seq = PngSequence(background)
    assert seq.encode(background.copy()) == encode_png(background, BACKGROUND_LEVEL)
    # A frame that differs in one band shares every other band's bytes with the background's file.
    frame = background.copy()
    frame[BAND + 2, 4] ^= 0xFF
    a, b = (_chunks(seq.encode(x))[1][1] for x in (background, frame))
    assert a != b and len(a) > 20
    assert a[:40] == b[:40]  # the first band, and the zlib header before it


def test_the_bytes_depend_on_the_frame_and_background_alone():
    rng = np.random.default_rng(5)
    background = _image(rng, 4 * BAND, 24, 4, np.uint8)
    frames = _frames(background, rng)
    first = [PngSequence(background).encode(f) for f in frames]
    again = PngSequence(background)
    assert [again.encode(f) for f in reversed(frames)][::-1] == first  # order does not matter
    threaded = PngSequence(background)
    out = [None] * len(frames)
    threads = [threading.Thread(target=lambda k=k: out.__setitem__(k, threaded.encode(frames[k])))
               for k in range(len(frames))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert out == first


def test_a_background_seen_before_in_the_process_is_not_compressed_again(monkeypatch):
    """The next shot on the same plate takes the plate's bands from the last one: the same bytes, no
    band compressed at the background's level. An equal background is found by its rows in full: one
    changed pixel, or the first array changed in place since, is compressed anew."""
    from bouncecomp.export import png

    monkeypatch.setattr(png, "_KEPT", [])
    levels = []
    band = png._band

    def counted(rows, bpp, level):
        levels.append(level)
        return band(rows, bpp, level)

    monkeypatch.setattr(png, "_band", counted)
    rng = np.random.default_rng(11)
    background = _image(rng, 3 * BAND + 2, 20, 3, np.uint8)
    frame = background.copy()
    frame[BAND + 1, 3] ^= 0xFF
    first = PngSequence(background).encode(frame)
    assert levels.count(BACKGROUND_LEVEL) == 4
    levels.clear()
    assert PngSequence(background.copy()).encode(frame) == first
    assert levels == [png.FRAME_LEVEL]  # only the frame's own band
    background[0, 0] ^= 0xFF  # the first plate changed in place: its kept copy is not it any more
    levels.clear()
    assert PngSequence(background).encode(background) == encode_png(background, BACKGROUND_LEVEL)
    assert levels.count(BACKGROUND_LEVEL) == 4 + 4  # the new plate's bands, then encode_png's own
    # A gray background of the same bytes is another image (another filter step): not taken for it.
    gray = np.ascontiguousarray(background.reshape(background.shape[0], -1))
    assert PngSequence(gray).encode(gray) == encode_png(gray, BACKGROUND_LEVEL)
    # Backgrounds over KEEP_BYTES are compressed again each time, and not held.
    monkeypatch.setattr(png, "KEEP_BYTES", 100)
    monkeypatch.setattr(png, "_KEPT", [])
    PngSequence(background).encode(background)
    assert png._KEPT == []


def test_the_rows_a_frame_was_drawn_in_give_the_same_bytes_as_comparing_every_band():
    """``changed``: the bands wholly outside the rows a frame was drawn in are the background's, uncompared;
    the file is the same bytes as when every band is compared, wherever the rows start and end."""
    rng = np.random.default_rng(6)
    background = _image(rng, 5 * BAND + 7, 40, 3, np.uint8)
    seq = PngSequence(background)
    for first, end in ((0, 3), (BAND - 1, BAND + 1), (BAND, 2 * BAND), (2 * BAND + 5, 5 * BAND + 7), (17, 60)):
        frame = background.copy()
        frame[first:end, 5:30] = _image(rng, end - first, 25, 3, np.uint8)
        assert seq.encode(frame, (first, end)) == seq.encode(frame)
        assert np.array_equal(_decoded(seq.encode(frame, (first, end))), frame)
    # No rows drawn: the background's own file.
    assert seq.encode(background.copy(), (0, 0)) == seq.encode(background)


@pytest.mark.parametrize("channels,dtype", [(None, np.uint8), (4, np.uint8), (None, np.uint16), (4, np.uint16)])
def test_a_patch_over_the_background_is_the_bytes_of_the_frame_it_makes(channels, dtype):
    """``encode_over``: the background with a patch over it, anywhere (across band edges, over the frame's
    edges, wholly outside, empty), gives the bytes ``encode`` gives for that frame."""
    rng = np.random.default_rng(7)
    background = _image(rng, 4 * BAND + 5, 50, channels, dtype)
    seq = PngSequence(background)
    for h, w, x0, y0 in ((7, 9, 3, BAND - 2), (BAND, 50, 0, BAND), (30, 20, -6, -4), (12, 15, 44, 4 * BAND),
                         (5, 5, 60, 10), (5, 5, 10, -9), (0, 0, 0, 0), (4 * BAND + 5, 50, 0, 0)):
        patch = _image(rng, h, w, channels, dtype) if h and w else np.zeros((0, 0, channels)[:background.ndim], dtype)
        frame = background.copy()
        ya, yb, xa, xb = max(0, y0), min(frame.shape[0], y0 + h), max(0, x0), min(frame.shape[1], x0 + w)
        if ya < yb and xa < xb:
            frame[ya:yb, xa:xb] = patch[ya - y0:yb - y0, xa - x0:xb - x0]
        assert seq.encode_over(patch, x0, y0) == seq.encode(frame)
    # A patch equal to the background where it lies costs no new band.
    assert seq.encode_over(background[BAND:2 * BAND + 3, 10:30], 10, BAND) == seq.encode(background)
    with pytest.raises(ValueError):
        seq.encode_over(np.zeros((3, 3, 3), dtype), 0, 0)


def test_a_frame_of_another_shape_or_type_is_refused():
    seq = PngSequence(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(ValueError, match="not the sequence"):
        seq.encode(np.zeros((8, 9, 3), np.uint8))
    with pytest.raises(ValueError, match="not the sequence"):
        seq.encode(np.zeros((8, 8, 3), np.uint16))
    with pytest.raises(ValueError, match="uint8 or uint16"):
        encode_png(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="non-empty"):
        encode_png(np.zeros((0, 4), np.uint8))


def test_a_file_that_cannot_be_written_is_a_shot_error_naming_it(tmp_path):
    seq = PngSequence(np.zeros((4, 4), np.uint8))
    target = tmp_path / "missing-folder" / "f.0001.png"
    with pytest.raises(ShotError, match="could not write image") as err:
        seq.write(target, np.zeros((4, 4), np.uint8))
    assert "f.0001.png" in str(err.value)
