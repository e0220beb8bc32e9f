"""Procedural ball textures, drawn with numpy: one function per ``Ball.pattern``.

Every texture is an equirectangular map of the ball's surface in the ball's own
frame, laid out the way ``uv_sphere`` and pyrender sample it: column ``j`` is
longitude phi = 2 pi (j + 0.5) / W, row ``i`` is polar angle
theta = pi (1 - (i + 0.5) / H) (pyrender flips images on upload, so row 0 is
theta = pi), and the point is d = (sin theta cos phi, cos theta, -sin theta sin phi).

A pattern is a function of those unit directions, not of (u, v): seams and
panels are drawn in 3D, so nothing is distorted or cut at the poles or the
texture's wrap-around column. Each pattern returns a linear albedo and, where
the ball has relief (golf dimples, basketball pebbles), a tangent-space normal
map in the frame pyrender's shader builds (T = dP/du, B = N x T, N); see
``_normal_map``. Results are cached per (pattern, colours, size): a preset's
textures are drawn once per process, and a shot that uses the cache keeps them
in the cache folder for the next process (``ball_texture(store=...)``).

Sizes are in the ball's angular units (radians of arc on the unit sphere), so a
pattern looks the same on every radius; preset colours are linear RGB.
"""
from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

import numpy as np

from ..config import PATTERNS, Ball
from .composite import encode_srgb8

TEXTURE_WIDTH = 1024
"""Texels around the equator: 1.5 texels per screen pixel for a ball 220 px across."""


@dataclass(frozen=True)
class BallTexture:
    """One ball's maps. albedo: (H, W, 3) uint8 sRGB (pyrender decodes base colour as sRGB);
    normal: (H, W, 3) uint8 tangent-space normals (x, y, z) * 127.5 + 127.5, or None for a smooth ball."""

    albedo: np.ndarray
    normal: np.ndarray | None


# ---------------------------------------------------------------------------
# The sphere's texel grid and helpers
# ---------------------------------------------------------------------------
def texel_directions(width: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) unit directions of the texel centres (H = W / 2) and (H, W, 3) unit tangents dP/du."""
    height = width // 2
    phi = (np.arange(width) + 0.5) / width * 2.0 * math.pi
    theta = math.pi * (1.0 - (np.arange(height) + 0.5) / height)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(t) * np.cos(p), np.cos(t), -np.sin(t) * np.sin(p)], axis=-1)
    tangent = np.stack([-np.sin(p), np.zeros_like(p), -np.cos(p)], axis=-1)
    return d, tangent


def _band(distance: np.ndarray, half_width: float, texel: float) -> np.ndarray:
    """Coverage in [0, 1] of a line of ``half_width`` radians at ``distance`` radians, with a one-texel ramp."""
    return np.clip((half_width - distance) / texel + 0.5, 0.0, 1.0)


def _mix(a, b, t: np.ndarray) -> np.ndarray:
    t = t[..., None]
    return (1.0 - t) * np.asarray(a, dtype=np.float64) + t * np.asarray(b, dtype=np.float64)


_LATTICE_BITS = 16


@functools.lru_cache(maxsize=16)
def _lattice(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random(1 << _LATTICE_BITS).astype(np.float32)


def value_noise(p: np.ndarray, frequency: float, seed: int = 0) -> np.ndarray:
    """Smooth 3D value noise in [0, 1] at points p (..., 3), ``frequency`` lattice cells per unit; float32.

    Trilinear blend of hashed lattice values with a smoothstep fade; seamless on
    the sphere because it is evaluated at the 3D points. The hash multiplies each
    lattice coordinate by a large odd constant (int32, wrapping) and XORs them;
    its low 16 bits index a table of random values.
    """
    q = np.asarray(p, dtype=np.float32) * np.float32(frequency)
    i = np.floor(q)
    f = q - i
    f = f * f * (3.0 - 2.0 * f)
    i = i.astype(np.int32)
    table = _lattice(seed)
    mask = np.int32((1 << _LATTICE_BITS) - 1)
    primes = (np.int32(73856093), np.int32(19349663), np.int32(83492791))
    with np.errstate(over="ignore"):
        hx = [i[..., 0] * primes[0], (i[..., 0] + 1) * primes[0]]
        hy = [i[..., 1] * primes[1], (i[..., 1] + 1) * primes[1]]
        hz = [i[..., 2] * primes[2], (i[..., 2] + 1) * primes[2]]
    fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
    out = 0.0
    for dz, wz in ((0, 1.0 - fz), (1, fz)):
        plane = 0.0
        for dy, wy in ((0, 1.0 - fy), (1, fy)):
            hyz = hy[dy] ^ hz[dz]
            row = table[(hx[0] ^ hyz) & mask] * (1.0 - fx) + table[(hx[1] ^ hyz) & mask] * fx
            plane = plane + wy * row
        out = out + wz * plane
    return out


def fbm(p: np.ndarray, frequency: float, octaves: int = 3, seed: int = 0) -> np.ndarray:
    """Sum of ``octaves`` value noises doubling in frequency, halving in weight; in [0, 1]."""
    total, weight, norm = 0.0, 1.0, 0.0
    for k in range(octaves):
        total = total + weight * value_noise(p, frequency * 2 ** k, seed + k)
        norm += weight
        weight *= 0.5
    return total / norm


def _normal_map(d: np.ndarray, tangent: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(H, W, 3) perturbed unit normals (ball frame) -> uint8 tangent-space map.

    pyrender's fragment shader builds its frame from screen derivatives as
    T = dP/du (orthogonalised against N), B = N x T, N = the mesh normal, and
    reads n = 2 * texel - 1 (the normal texture is sampled as linear data).
    """
    b = np.cross(d, tangent)
    local = np.stack([(normal * tangent).sum(-1), (normal * b).sum(-1), (normal * d).sum(-1)], axis=-1)
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    return np.clip(np.round(local * 127.5 + 127.5), 0, 255).astype(np.uint8)


def _bump(d: np.ndarray, tangent: np.ndarray, height, strength: float, eps: float) -> np.ndarray:
    """Perturbed normals of the height field ``height(points) -> (...)`` (radians of relief per radian of arc).

    The slope is taken by finite differences ``eps`` radians along T and B in 3D,
    which avoids the poles' singular (theta, phi) derivatives.
    """
    b = np.cross(d, tangent)
    h0 = height(d)
    ht = height(d + eps * tangent)
    hb = height(d + eps * b)
    n = d - strength * ((ht - h0)[..., None] * tangent + (hb - h0)[..., None] * b) / eps
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


NEAR_BLOCK = 8
"""Texels a side of the blocks ``_nearest`` first tests as a whole."""


def _nearest(d: np.ndarray, points: np.ndarray, within: float) -> tuple[np.ndarray, np.ndarray]:
    """For (..., 3) unit d and (k, 3) unit points: angle (...) to the nearest point and its index (...).

    Only points within ``within`` radians are looked for (the queries far from
    every point then stop early, which makes this several times faster); farther
    texels get angle inf and index -1. A texel grid (H, W, 3) is first tested a
    block at a time (``_near_blocks``), and only the texels of blocks that can hold
    a point within reach are looked up one by one: each texel's answer is the one
    it would get alone, and a thin pattern (the tennis seam) costs a third as much.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    bound = 2.0 * math.sin(min(within, math.pi) / 2.0)
    flat = d.reshape(-1, 3)
    angle = np.full(len(flat), np.inf)
    idx = np.full(len(flat), -1, dtype=np.intp)
    look = _near_blocks(d, tree, within)
    look = np.arange(len(flat)) if look is None else np.flatnonzero(look.ravel())
    chord, i = tree.query(flat[look], k=1, distance_upper_bound=bound, workers=-1)
    near = np.isfinite(chord)
    angle[look[near]] = 2.0 * np.arcsin(np.clip(chord[near] / 2.0, 0.0, 1.0))
    idx[look[near]] = i[near]
    return angle.reshape(d.shape[:-1]), idx.reshape(d.shape[:-1])


def _near_blocks(d: np.ndarray, tree, within: float) -> np.ndarray | None:
    """(H, W) bool: the texels of the NEAR_BLOCK-square blocks of grid ``d`` (H, W, 3) that may lie within
    ``within`` radians of a point of ``tree``; None when ``d`` is no such grid. A texel is at most the
    block's radius (the largest angle from its centre direction to its texels) from that centre, so a
    block whose centre is farther than ``within`` plus the largest radius from every point holds no
    texel within reach (the triangle inequality on the sphere)."""
    b = NEAR_BLOCK
    if d.ndim != 3 or d.shape[0] % b or d.shape[1] % b or d.shape[0] < 2 * b or d.shape[1] < 2 * b:
        return None
    H, W = d.shape[:2]
    blocks = d.reshape(H // b, b, W // b, b, 3)
    centre = blocks.sum(axis=(1, 3))
    centre /= np.linalg.norm(centre, axis=-1, keepdims=True)
    cos = np.einsum("ipjqk,ijk->ipjq", blocks, centre)
    radius = float(np.arccos(np.clip(cos.min(), -1.0, 1.0)))
    reach = min(within + radius + 1e-6, math.pi)
    chord, _ = tree.query(centre.reshape(-1, 3), k=1, distance_upper_bound=2.0 * math.sin(reach / 2.0))
    hit = np.isfinite(chord).reshape(H // b, W // b)
    return np.repeat(np.repeat(hit, b, axis=0), b, axis=1)


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) nearly uniform unit vectors (golden-angle spiral)."""
    k = np.arange(n) + 0.5
    y = 1.0 - 2.0 * k / n
    r = np.sqrt(1.0 - y * y)
    a = math.pi * (3.0 - math.sqrt(5.0)) * k
    return np.stack([r * np.cos(a), y, r * np.sin(a)], axis=1)


# ---------------------------------------------------------------------------
# Patterns: (directions, tangents, ball, texel radians) -> (albedo linear (H, W, 3), normals or None)
# ---------------------------------------------------------------------------
def _plain(d, tangent, ball, texel):
    # A faint mottling so a plain ball is not a CG-flat disc; too weak to read as a pattern.
    shade = 1.0 + 0.03 * (fbm(d, 6.0, 3, seed=11) - 0.5)
    return np.asarray(ball.color) * shade[..., None], None


def tennis_seam(samples: int = 4096, b: float = 0.27) -> np.ndarray:
    """(samples, 3) points on a tennis ball's seam: the classic curve
    (a cos t + b cos 3t, a sin t - b sin 3t, 2 sqrt(ab) sin 2t), a + b = 1, which lies on the unit sphere
    and splits it into two congruent dog-bone halves."""
    a = 1.0 - b
    t = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
    pts = np.stack([a * np.cos(t) + b * np.cos(3 * t), 2.0 * math.sqrt(a * b) * np.sin(2 * t),
                    a * np.sin(t) - b * np.sin(3 * t)], axis=1)
    return pts / np.linalg.norm(pts, axis=1, keepdims=True)


SEAM_HALF_WIDTH = 0.055
"""Tennis seam half-width in radians: ~3.7 mm on a 33.5 mm radius (the rubber seam is ~6-8 mm wide)."""


def _tennis(d, tangent, ball, texel):
    dist, _ = _nearest(d, tennis_seam(), within=4.0 * SEAM_HALF_WIDTH)
    seam = _band(dist, SEAM_HALF_WIDTH, texel)
    # Felt: fibre noise at two scales, and the nap is darker in the groove along the seam's edges.
    felt = 0.88 + 0.2 * fbm(d, 18.0, 3, seed=3) + 0.06 * (value_noise(d, 140.0, seed=4) - 0.5)
    groove = 1.0 - 0.25 * np.exp(-((dist - SEAM_HALF_WIDTH) / (1.5 * texel + 0.01)) ** 2)
    base = np.asarray(ball.color) * (felt * groove)[..., None]
    return _mix(base, ball.secondary_color, seam), None


BASKETBALL_LINE_HALF_WIDTH = 0.024
"""Half-width of the black channels in radians (~3 mm on a 119 mm radius)."""
BASKETBALL_CURVE_DEG = 50.0
"""Angular radius of the two curved channels around the ball's +-x axis."""


def _basketball(d, tangent, ball, texel):
    x, y = d[..., 0], d[..., 1]
    # Two perpendicular great circles (planes x = 0 and y = 0, meeting at +-z) and
    # two small circles around +-x, which lies in one great circle and is normal to the other.
    dist = np.minimum(np.arcsin(np.abs(y)), np.arcsin(np.abs(x)))
    dist = np.minimum(dist, np.abs(np.arccos(np.clip(np.abs(x), 0, 1)) - math.radians(BASKETBALL_CURVE_DEG)))
    line = _band(dist, BASKETBALL_LINE_HALF_WIDTH, texel)
    pebble = value_noise(d, 90.0, seed=21)
    base = np.asarray(ball.color) * (0.9 + 0.15 * fbm(d, 5.0, 2, seed=22) + 0.08 * (pebble - 0.5))[..., None]
    albedo = _mix(base, ball.secondary_color, line)

    def height(p):
        # Pebbles, flattened inside the channels (they are smooth grooves).
        p = p / np.linalg.norm(p, axis=-1, keepdims=True)
        return 0.004 * value_noise(p, 90.0, seed=21) - 0.006 * line_of(p)

    def line_of(p):
        px, py = np.abs(p[..., 0]), np.abs(p[..., 1])
        dd = np.minimum(np.minimum(np.arcsin(np.clip(py, 0, 1)), np.arcsin(np.clip(px, 0, 1))),
                        np.abs(np.arccos(np.clip(px, 0, 1)) - math.radians(BASKETBALL_CURVE_DEG)))
        return np.clip(1.0 - dd / (2 * BASKETBALL_LINE_HALF_WIDTH), 0.0, 1.0)

    return albedo, _bump(d, tangent, height, 1.0, 0.5 * texel)


@functools.lru_cache(maxsize=1)
def truncated_icosahedron() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face normals (32, 3), face plane distances (32,) and is-pentagon flags (32,) of a truncated icosahedron.

    Vertices: the even permutations of (0, +-1, +-3 phi), (+-1, +-(2 + phi), +-2 phi),
    (+-phi, +-2, +-phi^3); the 12 pentagons face the icosahedron's vertices, the
    20 hexagons its face centres (the dodecahedron's vertices).
    """
    g = (1 + math.sqrt(5)) / 2
    base = [(0, 1, 3 * g), (1, 2 + g, 2 * g), (g, 2, g ** 3)]
    verts = set()
    for bx, by, bz in base:
        for sx in (-1, 1):
            for sy in (-1, 1):
                for sz in (-1, 1):
                    v = (sx * bx, sy * by, sz * bz)
                    for k in range(3):  # cyclic permutations are the even ones
                        verts.add(tuple(round(c, 9) for c in (v[k % 3], v[(k + 1) % 3], v[(k + 2) % 3])))
    verts = np.array(sorted(verts))
    ico = [(0, s1, s2 * g) for s1 in (-1, 1) for s2 in (-1, 1)]
    ico = [(p[k % 3], p[(k + 1) % 3], p[(k + 2) % 3]) for p in ico for k in range(3)]
    ico = np.array(ico, dtype=np.float64)
    # The hexagons face the icosahedron's 20 faces: triples of vertices an edge (2) apart.
    near = np.isclose(np.linalg.norm(ico[:, None] - ico[None], axis=-1), 2.0)
    faces = {tuple(sorted((i, j, k))) for i in range(12) for j in range(12) for k in range(12)
             if near[i, j] and near[j, k] and near[i, k]}
    centres = np.array([ico[list(f)].mean(axis=0) for f in sorted(faces)])
    normals = np.concatenate([ico, centres])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    dist = (verts @ normals.T).max(axis=0)
    return normals, dist, np.arange(len(normals)) < len(ico)


SOCCER_SEAM_HALF_WIDTH = 0.008
"""Half-width of the stitched seams between panels, radians (~0.9 mm on 110 mm)."""


def _soccer(d, tangent, ball, texel):
    normals, dist, pentagon = truncated_icosahedron()
    # A ray from the centre leaves the polyhedron through the face whose plane it meets first:
    # the largest (d . n) / distance. That is the radial projection of the faces onto the sphere.
    reach = (d.reshape(-1, 3) @ normals.T) / dist
    rows = np.arange(len(reach))
    best = np.argmax(reach, axis=1)
    r1 = reach[rows, best]
    reach[rows, best] = -np.inf
    second = np.argmax(reach, axis=1)
    r2 = reach[rows, second]
    # Angular distance to the panel edge, to first order: the gap between the two reaches over
    # the rate at which it changes along the sphere (the tangential part of its gradient).
    flat = d.reshape(-1, 3)
    grad = normals[best] / dist[best, None] - normals[second] / dist[second, None]
    grad -= (grad * flat).sum(-1, keepdims=True) * flat
    gap = ((r1 - r2) / np.maximum(np.linalg.norm(grad, axis=-1), 1e-9)).reshape(d.shape[:-1])
    panel = pentagon[best].reshape(d.shape[:-1]).astype(np.float64)
    albedo = _mix(ball.color, ball.secondary_color, panel)
    seam = _band(gap, SOCCER_SEAM_HALF_WIDTH, texel)
    albedo = albedo * (1.0 - 0.55 * seam)[..., None]
    return albedo * (0.97 + 0.05 * fbm(d, 8.0, 2, seed=31))[..., None], None


def _table_tennis(d, tangent, ball, texel):
    # Two moulded halves glued at the equator: a faint line (no maker's mark).
    seam = _band(np.abs(np.arcsin(np.clip(d[..., 1], -1, 1))), 0.5 * texel + 0.004, texel)
    shade = (1.0 - 0.06 * seam) * (1.0 + 0.02 * (fbm(d, 6.0, 2, seed=41) - 0.5))
    return np.asarray(ball.color) * shade[..., None], None


GOLF_DIMPLES = 352
GOLF_DIMPLE_FILL = 0.47
"""Dimple radius as a share of the mean spacing sqrt(4 pi / n): dimples nearly touch, as on a real ball."""


def _golf(d, tangent, ball, texel):
    centres = fibonacci_sphere(GOLF_DIMPLES)
    rho0 = GOLF_DIMPLE_FILL * math.sqrt(4.0 * math.pi / GOLF_DIMPLES)
    rho, idx = _nearest(d, centres, within=1.05 * rho0)
    inside = np.clip(1.0 - (rho / rho0) ** 2, 0.0, 1.0)
    # Albedo: the dimple floors are a little shaded (the preset's secondary colour), which
    # is what shows the dimples on a ball only a few pixels across.
    albedo = _mix(ball.color, ball.secondary_color, 0.22 * inside)
    # Relief: a paraboloid cup h = -D (1 - rho^2 / rho0^2); its slope 2 D rho / rho0^2 tilts the
    # normal towards the cup's centre. D = 0.22 rho0 gives a 24 degree rim.
    depth = 0.22 * rho0
    c = centres[np.maximum(idx, 0)]
    away = d - c                                             # tangent direction away from the centre
    away -= (away * d).sum(-1, keepdims=True) * d
    away /= np.maximum(np.linalg.norm(away, axis=-1, keepdims=True), 1e-12)
    slope = np.where(rho < rho0, 2.0 * depth * rho / rho0 ** 2, 0.0)
    n = d - slope[..., None] * away
    return albedo, n / np.linalg.norm(n, axis=-1, keepdims=True)


BEACH_GORES = 6
BEACH_CAP_DEG = 16.0


def _stripes(d, tangent, ball, texel):
    # Six gores around the ball's y axis, alternating the two colours, white-ish caps at the poles.
    lon = np.arctan2(-d[..., 2], d[..., 0]) % (2 * math.pi)
    width = 2 * math.pi / BEACH_GORES
    k = np.floor(lon / width).astype(int)
    # Distance to the nearest gore edge along the parallel, in radians of arc.
    edge = np.minimum(lon - k * width, (k + 1) * width - lon) * np.sqrt(np.clip(1 - d[..., 1] ** 2, 0, 1))
    t = (k % 2).astype(np.float64)
    albedo = _mix(ball.color, ball.secondary_color, t)
    polar = np.arccos(np.clip(np.abs(d[..., 1]), 0, 1))          # angle from the nearest pole
    cap = _band(polar, math.radians(BEACH_CAP_DEG), texel)
    albedo = _mix(albedo, ball.secondary_color, cap)
    weld = _band(edge, 0.5 * texel + 0.002, texel) * (1 - cap)
    return albedo * (1.0 - 0.12 * weld)[..., None], None


BOWLING_HOLES = ((0.0, 0.12), (0.55, 0.1), (0.55, -0.1))
"""(polar offset, lateral offset) radians of the thumb hole and the two finger holes, around the ball's -z."""


def _bowling(d, tangent, ball, texel):
    # Marbled resin: domain-warped noise mixes the base with a lighter, bluer swirl.
    warp = np.stack([fbm(d, 2.0, 3, seed=s) for s in (51, 52, 53)], axis=-1) - 0.5
    swirl = fbm(d + 1.2 * warp, 3.0, 4, seed=54)
    vein = np.clip((swirl - 0.45) * 4.0, 0.0, 1.0)
    base = np.asarray(ball.color)
    albedo = _mix(base, np.minimum(base * 3.0 + np.array([0.01, 0.02, 0.04]), 1.0), vein)
    # Thumb and finger holes: dark discs, with a lighter bevelled rim.
    for (a, b), radius in zip(BOWLING_HOLES, (0.125, 0.1, 0.1)):
        c = np.array([math.sin(b), math.sin(a), -math.cos(a) * math.cos(b)])
        c /= np.linalg.norm(c)
        rho = np.arccos(np.clip(d @ c, -1, 1))
        hole = _band(rho, radius, texel)
        rim = _band(np.abs(rho - radius - 0.01), 0.008, texel)
        albedo = _mix(albedo, ball.secondary_color, hole)
        albedo = albedo + 0.05 * rim[..., None]
    return albedo, None


_PATTERN_FUNCS = {"plain": _plain, "tennis": _tennis, "basketball": _basketball, "soccer": _soccer,
                  "table-tennis": _table_tennis, "golf": _golf, "stripes": _stripes, "bowling": _bowling}
assert set(_PATTERN_FUNCS) == set(PATTERNS), "every config.PATTERNS entry needs a texture"


def _draw(pattern: str, color: tuple, secondary: tuple, width: int) -> dict:
    """A pattern's maps as arrays: "albedo" and, for a ball with relief, "normal"."""
    d, tangent = texel_directions(width)
    stand_in = Ball(name="texture", radius=1.0, mass=1.0, restitution=0.5, color=color,
                    secondary_color=secondary, pattern=pattern)
    albedo, normals = _PATTERN_FUNCS[pattern](d, tangent, stand_in, 2.0 * math.pi / width)
    maps = {"albedo": encode_srgb8(np.clip(albedo, 0.0, 1.0))}
    if normals is not None:
        maps["normal"] = _normal_map(d, tangent, normals)
    return maps


_TEXTURES: dict[tuple, BallTexture] = {}
_TEXTURES_KEPT = 16


def _texture_key(ball: Ball, width: int) -> tuple:
    """What a ball's maps depend on: its pattern, its two colours and the map's width."""
    return (ball.pattern, tuple(ball.color), tuple(ball.secondary_color), int(width))


def ball_texture(ball: Ball, width: int = TEXTURE_WIDTH, *, store=None) -> BallTexture:
    """The maps of ``ball``'s pattern in its colours (read-only arrays), drawn once per process.

    ``store``: where the drawn maps are kept between processes, a callable ``(kind, parts, draw) ->
    maps`` (``cache.cached_arrays``, which the render stage passes when the shot uses the cache), so
    the next process does not draw them again: about 0.5 s at the default width, and the maps are
    the same. None: drawn here.
    """
    if ball.pattern not in _PATTERN_FUNCS:
        raise ValueError(f"unknown ball pattern {ball.pattern!r} (known: {', '.join(PATTERNS)})")
    key = _texture_key(ball, width)
    drawing = _DRAWING.get(key)
    if drawing is not None and drawing is not threading.current_thread():
        drawing.join()  # draw_soon's thread: its maps, or (if it failed) drawn again here, raising here
        _DRAWING.pop(key, None)
    texture = _TEXTURES.get(key)
    if texture is None:
        parts = {"pattern": key[0], "color": list(key[1]), "secondary": list(key[2]), "width": key[3]}
        maps = store("ball texture", parts, lambda: _draw(*key)) if store is not None else _draw(*key)
        for m in maps.values():
            m.setflags(write=False)
        texture = BallTexture(maps["albedo"], maps.get("normal"))
        if len(_TEXTURES) >= _TEXTURES_KEPT:
            _TEXTURES.pop(next(iter(_TEXTURES)))
        _TEXTURES[key] = texture
    return texture


_DRAWING: dict[tuple, threading.Thread] = {}


class _NotKept(Exception):
    """The store has no maps for the ball (draw_soon's look before it draws)."""


def _not_kept():
    raise _NotKept


def draw_soon(ball: Ball, width: int = TEXTURE_WIDTH, *, store=None) -> None:
    """Start drawing ``ball``'s maps on a thread of their own, for a shot that renders in this process:
    NumPy and the k-d tree's query release the GIL for most of the half second, so the maps are drawn
    while the scene is built. ``ball_texture`` then waits for them. What the drawing imports on first
    use (NumPy's random module, SciPy's k-d tree, the cache's writer) is imported here, on the calling
    thread: imports on two threads at once can deadlock in the loader."""
    key = _texture_key(ball, width)
    if key in _TEXTURES or key in _DRAWING or ball.pattern not in _PATTERN_FUNCS:
        return
    if store is not None:  # kept there already: read now (milliseconds), and nothing to draw or import
        try:
            ball_texture(ball, width, store=lambda kind, parts, make: store(kind, parts, _not_kept))
            return
        except _NotKept:
            pass
    import numpy.random  # noqa: F401 - see above
    from scipy.spatial import cKDTree  # noqa: F401

    from .. import errors, workers  # noqa: F401 - cache.cached_arrays imports them on first use

    def draw() -> None:
        try:
            ball_texture(ball, width, store=store)
        except BaseException:  # noqa: BLE001 - ball_texture, asked again for the frames, raises it there
            pass

    thread = threading.Thread(target=draw, name="bouncecomp-texture", daemon=True)
    _DRAWING[key] = thread
    thread.start()
