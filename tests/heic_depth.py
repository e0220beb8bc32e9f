"""HEIC files with a depth image, as an iPhone portrait photo carries one, built for the tests.

pillow-heif 1.9 writes HEIC but not depth images, so the container is assembled here box by box
(ISO/IEC 23008-12): pillow-heif encodes the photo and the depth map as two one-item HEICs, and
``heic_with_depth`` merges them into one file: item 1 the photo (primary), item 2 the depth map,
hidden, with an ``auxC`` property of type ``urn:mpeg:hevc:2015:auxid:2`` (what libheif takes for
depth) and an ``auxl`` reference to the photo. ``depth_sei`` writes the aux_subtype that carries
the depth representation info SEI (payload 177: z_near/z_far/d_min/d_max and the representation
type), which libheif reads from there, as from Apple's files. Only the single-item, single-extent
files pillow-heif writes for small pictures are handled.
"""
import io
import struct

import numpy as np


def _box(typ: bytes, body: bytes) -> bytes:
    return struct.pack(">I4s", 8 + len(body), typ) + body


def _full(typ: bytes, version: int, flags: int, body: bytes) -> bytes:
    return _box(typ, struct.pack(">I", (version << 24) | flags) + body)


def _children(b: bytes, off: int, end: int) -> list[tuple[bytes, bytes]]:
    out = []
    while off < end:
        size, typ = struct.unpack(">I4s", b[off:off + 8])
        out.append((typ, b[off:off + size]))
        off += size
    return out


def _parse(data: bytes):
    """A one-item HEIC -> (ftyp box, {meta child type: box}, [ipco property boxes], [(essential, 1-based
    property index)] of the item, the item's coded bytes)."""
    top = dict(_children(data, 0, len(data)))
    meta = top[b"meta"]
    parts = dict(_children(meta, 12, len(meta)))
    iprp = parts[b"iprp"]
    ip = dict(_children(iprp, 8, len(iprp)))
    props = [raw for _, raw in _children(ip[b"ipco"], 8, len(ip[b"ipco"]))]
    ipma = ip[b"ipma"]
    version, flags = ipma[8], int.from_bytes(ipma[9:12], "big")
    pos, (count,) = 16, struct.unpack(">I", ipma[12:16])
    assoc = []
    for _ in range(count):
        pos += 2 if version < 1 else 4
        n = ipma[pos]
        pos += 1
        for _ in range(n):
            if flags & 1:
                v = struct.unpack(">H", ipma[pos:pos + 2])[0]
                assoc.append((bool(v >> 15), v & 0x7FFF))
                pos += 2
            else:
                assoc.append((bool(ipma[pos] >> 7), ipma[pos] & 0x7F))
                pos += 1
    iloc = parts[b"iloc"]
    v = iloc[8]
    osz, lsz = iloc[12] >> 4, iloc[12] & 15
    bsz = iloc[13] >> 4
    assert struct.unpack(">H", iloc[14:16])[0] == 1, "one item expected"
    pos = 16
    pos += 2 + (2 if v in (1, 2) else 0) + 2
    base = int.from_bytes(iloc[pos:pos + bsz], "big")
    pos += bsz
    pos += 2  # extent count (one)
    off = int.from_bytes(iloc[pos:pos + osz], "big")
    length = int.from_bytes(iloc[pos + osz:pos + osz + lsz], "big")
    return top[b"ftyp"], parts, props, assoc, data[base + off:base + off + length]


def heic_with_depth(rgb: np.ndarray, depth: np.ndarray, subtype: bytes = b"") -> bytes:
    """(H, W, 3) uint8 photo and (h, w) uint8 depth samples -> HEIC bytes; ``subtype``: auxC's aux_subtype."""
    import pillow_heif

    def encode(mode, arr):
        buf = io.BytesIO()
        pillow_heif.from_bytes(mode=mode, size=(arr.shape[1], arr.shape[0]), data=arr.tobytes()).save(
            buf, format="HEIF", quality=100)
        return buf.getvalue()

    ftyp, parts, props_a, assoc_a, data_a = _parse(encode("RGB", np.ascontiguousarray(rgb)))
    _, _, props_b, assoc_b, data_b = _parse(encode("L", np.ascontiguousarray(depth)))
    aux = _full(b"auxC", 0, 0, b"urn:mpeg:hevc:2015:auxid:2\x00" + subtype)
    ipco = _box(b"ipco", b"".join(props_a + props_b + [aux]))
    na = len(props_a)
    entries_b = [(e, i + na) for e, i in assoc_b] + [(True, na + len(props_b) + 1)]

    def entry(item, assoc):
        return struct.pack(">HB", item, len(assoc)) + b"".join(
            struct.pack(">H", (0x8000 if e else 0) | i) for e, i in assoc)

    ipma = _full(b"ipma", 0, 1, struct.pack(">I", 2) + entry(1, assoc_a) + entry(2, entries_b))
    iprp = _box(b"iprp", ipco + ipma)
    infe_a = _full(b"infe", 2, 0, struct.pack(">HH4s", 1, 0, b"hvc1") + b"\x00")
    infe_b = _full(b"infe", 2, 1, struct.pack(">HH4s", 2, 0, b"hvc1") + b"\x00")
    iinf = _full(b"iinf", 0, 0, struct.pack(">H", 2) + infe_a + infe_b)
    iref = _full(b"iref", 0, 0, _box(b"auxl", struct.pack(">HHH", 2, 1, 1)))
    pitm = _full(b"pitm", 0, 0, struct.pack(">H", 1))

    def iloc(start):
        return _full(b"iloc", 0, 0, bytes([0x44, 0x00]) + struct.pack(">H", 2)
                     + struct.pack(">HHHII", 1, 0, 1, start, len(data_a))
                     + struct.pack(">HHHII", 2, 0, 1, start + len(data_a), len(data_b)))

    def meta(start):
        return _full(b"meta", 0, 0, parts[b"hdlr"] + pitm + iloc(start) + iinf + iref + iprp)

    start = len(ftyp) + len(meta(0)) + 8
    return ftyp + meta(start) + _box(b"mdat", data_a + data_b)


def depth_sei(rep_type: int, z_near=None, z_far=None, d_min=None, d_max=None) -> bytes:
    """An auxC aux_subtype holding a depth_representation_info SEI (payload 177), as Apple writes it."""
    import math

    bits: list[int] = []

    def put(value, n):
        bits.extend((value >> (n - 1 - i)) & 1 for i in range(n))

    def ue(k):
        n = (k + 1).bit_length()
        put(0, n - 1)
        put(k + 1, n)

    def element(x):
        e = math.floor(math.log2(x))
        m = round((x / 2.0 ** e - 1.0) * (1 << 24))
        put(0, 1), put(e + 31, 7), put(23, 5), put(m, 24)

    flags = [v is not None for v in (z_near, z_far, d_min, d_max)]
    for f in flags:
        put(int(f), 1)
    ue(rep_type)
    if flags[2] or flags[3]:
        ue(0)
    for v in (z_near, z_far, d_min, d_max):
        if v is not None:
            element(v)
    put(1, 1)
    while len(bits) % 8:
        put(0, 1)
    payload = bytes(int("".join(map(str, bits[i:i + 8])), 2) for i in range(0, len(bits), 8))
    nal = bytes([0x4E, 0x01, 177, len(payload)]) + payload
    return struct.pack(">II", 4 + len(nal), len(nal)) + nal
