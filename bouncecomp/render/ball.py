"""Render the ball and its shadow, frame by frame, as layers to composite over the photo.

Per output frame (:func:`render_frame`), given the ball's states at N sub-frame
times across the shutter (N = 1 without motion blur):

1. **The scene** is a depth image aligned with the photo (``scene.SceneDepth``):
   the depth map the scene was built from, or the scene mesh rendered once to
   a depth image of the photo's size. It is never drawn.
2. **Windows.** The ball's window is the union of each sub-frame's exact
   projected outline plus a margin; the shadow's is where the shadow can fall
   (``shadow.shadow_window``: rays marched against a small copy of the scene
   depth). Everything below happens in those windows only, with the
   intrinsics shifted to them, so the cost follows the ball's size on screen,
   not the photo's resolution.
3. **Ball, N times.** Each sub-frame's ball is rendered alone in its own
   window, supersampled ``RenderSettings.samples`` times per axis (textured per
   ``Ball.pattern``, turned by its orientation, lit by the rig), its coverage
   cut where the scene depth is nearer (antialiased, ``SceneDepth.hidden``),
   area-filtered and accumulated premultiplied: the motion-blurred ball is the
   mean of the sub-frames in linear light, alpha-weighted.
4. **Shadow, N times.** The analytic soft shadow and contact occlusion of each
   sub-frame's ball on the visible scene surface of the shadow window
   (``shadow.shadow_matte``), averaged.

The GL work is the ball's colour pass, one per sub-frame; all passes share one
pyrender scene (pyrender re-uploads every mesh of a scene it has not just
rendered), toggling visibility. pyrender's world frame is our camera space
(OpenCV: +x right, +y down, +z forward); pyrender's camera looks down its -z
with +y up, so its pose in that world is diag(1, -1, -1).
"""
from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from ..camera import Intrinsics
from ..config import Ball, RenderSettings
from . import context
from .composite import Window, decode_srgb8, encode_srgb8
from . import shadow as shadows
from .lighting import LightRig, default_rig, direction_pose
from .scene import SceneDepth, supersample_positions
from .sphere import block_mean, quaternion_matrix, sphere_image_bounds, sphere_segments, uv_sphere
from .textures import ball_texture

__all__ = ["BallCrop", "BallLayer", "ShadowCrop", "composite_frame", "predict_seen", "quaternion_matrix",
           "render_ball", "render_ball_crop", "render_ball_sequence", "render_frame", "sphere_image_bounds"]

SceneMesh = tuple[np.ndarray, np.ndarray] | None

_DEFAULT_SETTINGS = RenderSettings()
_CAMERA_POSE = np.diag([1.0, -1.0, -1.0, 1.0])
_MARGIN_PX = 2
"""Pixels added around the projected outline: room for the filter and rounding."""
OCCLUSION_TOLERANCE = 0.002
"""The scene hides the ball only where nearer by more than this share of the depth (+ 2 mm): the depth
map and the mesh the ball bounces on differ by the mesh's chords and the depth's noise."""


@dataclass(frozen=True)
class BallLayer:
    """One frame of the ball.

    rgba: (H, W, 4) float32, linear RGB and straight alpha in [0, 1].
    depth: (H, W) float32 metres along +z of the visible ball surface, 0 where
    no ball is visible (alpha 0).
    """

    rgba: np.ndarray
    depth: np.ndarray

    @classmethod
    def empty(cls, width: int, height: int) -> BallLayer:
        return cls(np.zeros((height, width, 4), np.float32), np.zeros((height, width), np.float32))


@dataclass(frozen=True)
class BallCrop:
    """The part of a BallLayer the ball can touch: its render window, inside the image.

    rgba: (h, w, 4) float32 and depth: (h, w) float32, as in BallLayer, for the
    pixels x0 <= x < x0 + w, y0 <= y < y0 + h of the photo; h = w = 0 when the
    ball is not in view. Alpha may be 0 at the window's margin. With motion
    blur, alpha is the mean coverage over the shutter and depth the
    alpha-weighted mean depth.
    """

    rgba: np.ndarray
    depth: np.ndarray
    x0: int
    y0: int

    @classmethod
    def empty(cls) -> BallCrop:
        return cls(np.zeros((0, 0, 4), np.float32), np.zeros((0, 0), np.float32), 0, 0)

    @property
    def window(self) -> Window:
        return Window.of(self.depth, self.x0, self.y0)

    def paste(self, width: int, height: int) -> BallLayer:
        """The full-size layer of a ``width`` x ``height`` photo."""
        layer = BallLayer.empty(width, height)
        self.window.paste(layer.rgba, self.rgba)
        self.window.paste(layer.depth, self.depth)
        return layer


@dataclass(frozen=True)
class ShadowCrop:
    """The ball's shadow on the scene for one frame, as a matte over the window it touches.

    matte: (h, w) float32 in [0, 1], 1 = no shadow (multiply it over the plate,
    in linear light), for the pixels x0 <= x < x0 + w, y0 <= y < y0 + h of the
    photo; h = w = 0 when the shadow falls nowhere in view. Outside the window
    the matte is 1.
    """

    matte: np.ndarray
    x0: int
    y0: int

    @classmethod
    def empty(cls) -> ShadowCrop:
        return cls(np.ones((0, 0), np.float32), 0, 0)

    @property
    def window(self) -> Window:
        return Window.of(self.matte, self.x0, self.y0)

    def paste(self, width: int, height: int) -> np.ndarray:
        """(height, width) float32 full-size matte."""
        out = np.ones((height, width), np.float32)
        self.window.paste(out, self.matte)
        return out


def composite_frame(plate: np.ndarray, ball: BallCrop, shadow: ShadowCrop) -> np.ndarray:
    """(H, W, 3) uint8 sRGB: ``plate`` (H, W, 3) uint8 sRGB multiplied by the shadow matte, then the ball over it.

    Both steps in linear light and in one pass over the window the two crops
    touch (one decode and one encode, so the shadowed plate is not rounded to
    8 bits before the ball's edge is mixed over it). Pixels neither layer
    touches keep the plate's own bytes.
    """
    plate = np.asarray(plate)
    if plate.ndim != 3 or plate.shape[2] != 3 or plate.dtype != np.uint8:
        raise ValueError(f"plate must be (H, W, 3) uint8, got {plate.shape} {plate.dtype}")
    out = plate.copy()
    win = ball.window.union(shadow.window).clip(plate.shape[1], plate.shape[0])
    if win.empty:
        return out
    matte = np.ones((win.h, win.w), np.float32)
    rgba = np.zeros((win.h, win.w, 4), np.float32)
    shadow.window.paste(matte, shadow.matte, win)
    ball.window.paste(rgba, ball.rgba, win)
    region = plate[win.slices()]
    a = np.clip(rgba[..., 3:], 0.0, 1.0)
    lin = decode_srgb8(region) * np.clip(matte, 0.0, 1.0)[..., None]
    mixed = rgba[..., :3] * a + lin * (1.0 - a)
    touched = ((matte < 1.0) | (a[..., 0] > 0))[..., None]
    out[win.slices()] = np.where(touched, encode_srgb8(mixed), region)
    return out


# ---------------------------------------------------------------------------
# Windows
# ---------------------------------------------------------------------------
def _window(center, radius: float, K: Intrinsics) -> Window | None:
    """The ball's render window inside the image, None when the ball cannot be seen.

    Every frame gets its own exact window: resizing the renderer costs nothing
    measurable (EGL reallocates framebuffers, OSMesa rebinds its buffer), while
    rounding sizes up would shade pixels for nothing.
    """
    center = np.asarray(center, dtype=np.float64)
    if not np.all(np.isfinite(center)) or center[2] + radius <= 1e-3:
        return None
    bounds = sphere_image_bounds(center, radius, K)
    if bounds is None:  # straddles the camera plane: the image of the ball is unbounded
        return Window(0, 0, K.width, K.height)
    u0, u1, v0, v1 = bounds
    x0 = max(0, math.floor(u0) - _MARGIN_PX)
    y0 = max(0, math.floor(v0) - _MARGIN_PX)
    x1 = min(K.width, math.ceil(u1) + 1 + _MARGIN_PX)
    y1 = min(K.height, math.ceil(v1) + 1 + _MARGIN_PX)
    if x1 <= x0 or y1 <= y0:
        return None
    return Window(x0, y0, x1 - x0, y1 - y0)



# ---------------------------------------------------------------------------
# Visibility without rendering
# ---------------------------------------------------------------------------
SEEN, UNSEEN, UNSURE = 1, 0, -1
"""What :func:`predict_seen` says of a frame: the ball is seen, it is not, or only rendering can tell."""
_INNER = 0.95
"""Share of the radius the ball's mesh surely covers: its inscribed polygons (24 longitudes at the
coarsest) stand at most ~2% inside the sphere."""


def _frame_seen(K: Intrinsics, centers: np.ndarray, r: float, scene: SceneDepth | None, s: int) -> int:
    """SEEN, UNSEEN or UNSURE for one frame's sub-frame centres (N, 3): see :func:`predict_seen`."""
    unsure = False
    for c in centers:
        win = _window(c, r, K)
        if win is None:
            continue  # out of view or behind the camera: render_frame draws nothing of it
        if sphere_image_bounds(c, r, K) is None:
            return UNSURE  # straddles the camera plane
        u, v = (np.asarray(a, np.float64) for a in supersample_positions(K, win, s))
        d = np.stack(np.broadcast_arrays(((u - K.cx) / K.fx)[None, :], ((v - K.cy) / K.fy)[:, None],
                                         np.ones((len(v), 1))), axis=-1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        dist = float(np.linalg.norm(c))
        angle = np.arccos(np.clip(d @ (c / dist), -1.0, 1.0))
        # A supersampled pixel spans less than this angle from its centre (a pixel is at most
        # 1 / f radians), so one this far inside or outside an outline is wholly on that side of it.
        slack = 1.0 / (s * min(K.fx, K.fy))
        ri = _INNER * r
        inside = angle < math.asin(min(1.0, ri / dist)) - slack
        outside = angle > math.asin(min(1.0, r / dist)) + slack
        # Bounds of the rendered ball's depth over each supersampled pixel. Nearest: no point of the
        # ball is nearer than c_z - r. Farthest, where ``inside``: the mesh holds the inner sphere, so
        # it is met before the inner sphere's front, taken at the pixel's most oblique ray; + 1 mm
        # for the depth buffer.
        near = np.full(angle.shape, c[2] - r, np.float32)
        th = np.minimum(angle + slack, math.asin(min(1.0, ri / dist)))
        t_in = dist * np.cos(th) - np.sqrt(np.maximum(ri * ri - (dist * np.sin(th)) ** 2, 0.0))
        far = (t_in * np.minimum(d[..., 2] + slack, 1.0) + 0.001).astype(np.float32)
        if scene is None:  # nothing hides the ball
            if inside.any():
                return SEEN
            unsure = unsure or not outside.all()
            continue
        hid_far = scene.hidden(K, win, s, far, OCCLUSION_TOLERANCE * far + 0.002)
        if np.any(inside & (hid_far <= 0.5)):
            return SEEN  # a sample the ball surely covers, and the scene surely does not hide
        hid_near = scene.hidden(K, win, s, near, OCCLUSION_TOLERANCE * near + 0.002)
        if not np.all(outside | (hid_near >= 1.0)):
            unsure = True  # neither surely missed nor surely hidden somewhere
    return UNSURE if unsure else UNSEEN


def predict_seen(K: Intrinsics, positions, radius: float, scene_depth: SceneDepth | None,
                 samples: int = 2) -> np.ndarray:
    """Whether each frame's rendered ball will be seen (coverage > 0), without rendering it.

    K: intrinsics of the photo. positions: (T, N, 3) camera-space metres, the N
    sub-frame centres of each of T frames (N = 1 without motion blur).
    radius: metres. scene_depth: what hides the ball (as :func:`render_frame`
    gets it; None: nothing does). samples: RenderSettings.samples.

    Returns (T,) int8: SEEN, UNSEEN or UNSURE. The answer follows the
    renderer's own rules (its windows, its supersamples, ``SceneDepth.hidden``
    with its tolerance) with bounds on the mesh's outline and depth, so SEEN
    and UNSEEN are never wrong; UNSURE is left for frames that only a render
    decides (a sliver at the photo's edge, the rim just peeking past an
    occluder). Costs a few lookups per supersample of the ball's window.
    """
    P = np.asarray(positions, np.float64)
    if P.ndim == 2:
        P = P[:, None]
    s = int(samples)
    return np.array([_frame_seen(K, P[i], float(radius), scene_depth, s) for i in range(len(P))], np.int8)


# ---------------------------------------------------------------------------
# The cached pyrender scene
# ---------------------------------------------------------------------------
def _ball_key(ball: Ball) -> tuple:
    return (ball.radius, ball.color, ball.secondary_color, ball.pattern, ball.roughness, ball.metallic)


def _check_mesh(scene_mesh) -> tuple[np.ndarray, np.ndarray]:
    """Validate (vertices (n, 3), faces (m, 3)) before it reaches GL, where a bad index is a crash."""
    vertices, faces = (np.asarray(a) for a in scene_mesh)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"scene mesh must be vertices (n, 3) and faces (m, 3), got {vertices.shape} and {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"scene mesh faces index outside its {len(vertices)} vertices")
    return vertices, faces


def _mesh_digest(vertices: np.ndarray, faces: np.ndarray) -> str:
    """Content hash, so an unchanged scene mesh is uploaded to GL once, not every frame (~1 ms / 40k faces)."""
    h = hashlib.blake2b(digest_size=16)
    for arr in (vertices, faces):
        arr = np.ascontiguousarray(arr)
        h.update(f"{arr.dtype.str}{arr.shape}".encode())
        h.update(arr.data)
    return h.hexdigest()


class _Stage:
    """One pyrender scene holding camera, lights, ball and occluder, updated per pass."""

    def __init__(self, pyrender):
        self.pr = pyrender
        self.scene = pyrender.Scene(bg_color=(0.0, 0.0, 0.0, 0.0))
        self.camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=0.01, zfar=10.0)
        self.scene.add(self.camera, pose=_CAMERA_POSE)
        self.key = self.scene.add(pyrender.DirectionalLight())
        self.ball_key = None
        self.ball_nodes: dict[int, object] = {}   # segments -> node, one per level of detail
        self.occ_node = self.occ_mesh = self.occ_key = None
        self.occ_arrays = None
        self.scene_far = 10.0
        self.depths: dict = {}

    # -- content ------------------------------------------------------------
    def set_ball(self, ball: Ball, segments: int, pose: np.ndarray):
        """Place the ball's mesh with ``segments`` longitudes at ``pose``; return it (hidden)."""
        key = _ball_key(ball)
        if key != self.ball_key:
            for node in self.ball_nodes.values():
                self.scene.remove_node(node)
            self.ball_nodes, self.ball_key = {}, key
            tex = ball_texture(ball)
            pr = self.pr
            self.material = pr.MetallicRoughnessMaterial(
                baseColorFactor=(1.0, 1.0, 1.0, 1.0),
                baseColorTexture=pr.Texture(source=tex.albedo, source_channels="RGB"),
                normalTexture=None if tex.normal is None else pr.Texture(source=tex.normal, source_channels="RGB"),
                metallicFactor=float(ball.metallic), roughnessFactor=float(ball.roughness))
        if segments not in self.ball_nodes:
            positions, normals, uv, faces = uv_sphere(ball.radius, segments // 2, segments)
            prim = self.pr.Primitive(positions=positions.astype(np.float32), normals=normals.astype(np.float32),
                                     texcoord_0=uv.astype(np.float32), indices=faces.astype(np.uint32),
                                     material=self.material)
            self.ball_nodes[segments] = self.scene.add(self.pr.Mesh([prim], name=f"ball{segments}"))
        node = self.ball_nodes[segments]
        self.scene.set_pose(node, pose)
        return node.mesh

    def set_occluder(self, scene_mesh: SceneMesh) -> None:
        if scene_mesh is not None:
            ident = (id(scene_mesh[0]), id(scene_mesh[1]))
            if self.occ_arrays is not None and ident == self.occ_arrays[0]:
                return  # the very arrays of the last call (the pipeline's every frame): no re-hash
            arrays = scene_mesh
            scene_mesh = _check_mesh(scene_mesh)
        key = None if scene_mesh is None else _mesh_digest(*scene_mesh)
        # Keep the arrays alive with their ids, so an id cannot be reused by another array.
        self.occ_arrays = None if scene_mesh is None else (ident, arrays)
        if key == self.occ_key:
            return
        if self.occ_node is not None:
            self.scene.remove_node(self.occ_node)
            self.occ_node = self.occ_mesh = None
        if scene_mesh is not None:
            vertices, faces = scene_mesh
            # Depth only, so no normals or material; both windings, since pyrender's
            # depth pass culls back faces and the scene mesh's winding is not ours to know.
            prim = self.pr.Primitive(positions=np.asarray(vertices, np.float32),
                                     indices=context.two_sided_faces(faces).astype(np.uint32), mode=4)
            self.occ_mesh = self.pr.Mesh([prim], name="occluder")
            self.occ_node = self.scene.add(self.occ_mesh)
            z = np.asarray(vertices, np.float64)[:, 2]
            self.scene_far = float(max(z.max(), 0.1)) * 1.02 + 0.05 if len(z) else 10.0
        self.occ_key = key
        self.depths = {}

    def set_lights(self, rig: LightRig) -> None:
        self.key.light.intensity = float(rig.key_intensity)
        self.key.light.color = np.asarray(rig.key_color, dtype=np.float64)
        self.scene.set_pose(self.key, direction_pose(rig.key_direction))
        self.scene.ambient_light = np.asarray(rig.ambient, dtype=np.float64)

    def _show(self, ball_mesh=None, occluder: bool = False) -> None:
        for node in self.ball_nodes.values():
            node.mesh.is_visible = node.mesh is ball_mesh
        if self.occ_mesh is not None:
            self.occ_mesh.is_visible = occluder

    # -- passes -------------------------------------------------------------
    def _aim(self, K: Intrinsics, win: Window, s: int, znear: float, zfar: float, platform: str):
        """Point the camera at window ``win`` of K at ``s`` samples per pixel; return the sized renderer."""
        Kw = K.cropped(win.x0, win.y0, win.w, win.h).scaled(win.w * s, win.h * s)
        cam = self.camera
        # pyrender's cx, cy count from the pixel edge, ours from the first pixel's centre.
        cam.fx, cam.fy, cam.cx, cam.cy = Kw.fx, Kw.fy, Kw.cx + 0.5, Kw.cy + 0.5
        cam.znear, cam.zfar = znear, zfar
        return context.get_renderer(win.w * s, win.h * s, platform)

    def mesh_depth(self, K: Intrinsics, platform: str) -> SceneDepth:
        """The scene mesh rendered once to a depth image of K's size (cached per mesh and camera)."""
        key = (K.fx, K.fy, K.cx, K.cy, K.width, K.height)
        if key not in self.depths:
            # A near plane of 2 cm keeps 24-bit depth steps under a millimetre out to 8 m.
            renderer = self._aim(K, Window(0, 0, K.width, K.height), 1, 0.02, self.scene_far, platform)
            self._show(None, occluder=True)
            z = renderer.render(self.scene, self.pr.RenderFlags.DEPTH_ONLY)
            self.depths[key] = SceneDepth(np.array(z, np.float32), K)
        return self.depths[key]

    def ball_color(self, K: Intrinsics, win: Window, s: int, ball_mesh, znear: float, zfar: float,
                   platform: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coverage (h s, w s), linear RGB (h s, w s, 3) and depth (h s, w s) of the ball alone in ``win``."""
        renderer = self._aim(K, win, s, znear, zfar, platform)
        self._show(ball_mesh, occluder=False)
        pr = self.pr
        alpha_readback = context.has_alpha()
        color, ball_z = renderer.render(self.scene, pr.RenderFlags.RGBA if alpha_readback else pr.RenderFlags.NONE)
        if alpha_readback:
            # EGL resolves 4x MSAA over a (0, 0, 0, 0) background: colour is premultiplied by coverage.
            cover = color[..., 3].astype(np.float32) / 255.0
            straight = color[..., :3] / np.maximum(cover, 1.0 / 255.0)[..., None]
            rgb = context.decode_pyrender_rgb(np.clip(straight, 0, 255))
        else:
            cover = (ball_z > 0).astype(np.float32)
            rgb = context.decode_pyrender_rgb(color)
        return cover, rgb, ball_z


_stage: dict = {}


def _get_stage(platform: str) -> _Stage:
    pyrender = context.import_pyrender(platform)
    if "stage" not in _stage:
        _stage["stage"] = _Stage(pyrender)
    return _stage["stage"]


# ---------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------
def mesh_scene_depth(K: Intrinsics, scene_mesh: SceneMesh, platform: str = "auto") -> SceneDepth:
    """The scene mesh (vertices (n, 3) metres, faces (m, 3)) rendered to a depth image of K's size:
    what :func:`render_frame` hides the ball by when it is given only the mesh (cached per mesh and K)."""
    stage = _get_stage(platform)
    stage.set_occluder(scene_mesh)
    return stage.mesh_depth(K, platform)


def warm_up(ball: Ball, platform: str = "auto") -> None:
    """Make the GL context and compile what a shot of ``ball`` draws with, on a few pixels, before the scene is
    known (the render process does this while the main process builds the scene). Leaves no scene behind."""
    K = Intrinsics(fx=8.0, fy=8.0, cx=3.5, cy=3.5, width=8, height=8)
    triangle = (np.array([[-1.0, -1.0, 2.0], [1.0, -1.0, 2.0], [0.0, 1.0, 2.0]]), np.array([[0, 1, 2]]))
    mesh_scene_depth(K, triangle, platform)  # the occluder's depth pass
    render_frame(K, [(0.0, 0.0, 1.0)], [(0.0, 0.0, 0.0, 1.0)], ball, settings=RenderSettings(platform=platform))
    _get_stage(platform).set_occluder(None)


def render_frame(K: Intrinsics, positions, orientations, ball: Ball, scene_mesh: SceneMesh = None,
                 settings: RenderSettings = _DEFAULT_SETTINGS, *, lights: LightRig | None = None,
                 scene_depth: SceneDepth | None = None) -> tuple[BallCrop, ShadowCrop]:
    """Render one output frame: the ball's layer and its shadow matte, motion-blurred over the sub-frames.

    K: intrinsics of the photo. positions: (N, 3) ball centres, camera-space
    metres, and orientations: (N, 4) quaternions x, y, z, w (ball frame ->
    camera space), at N sub-frame times across the shutter (N = 1: a still).
    The scene, never drawn, hides the ball where it is nearer and receives the
    shadow (``settings.shadow``): give it as ``scene_depth`` (the depth map the
    scene was built from, aligned with the photo: per-pixel edges) or as
    ``scene_mesh`` (vertices (n, 3) camera-space metres, faces (m, 3) int),
    which is then rendered once to a depth image of the photo's size (cached).
    lights: the rig (default_rig()). Returns (BallCrop, ShadowCrop); either is
    empty when nothing of it is in view. A ball wholly outside the view or
    behind the camera, with no shadow in view, costs no GL work.
    Raises BackendUnavailable (with the fix) when no GL platform works.
    """
    s = int(settings.samples)
    if s < 1:
        raise ValueError(f"RenderSettings.samples must be >= 1, got {settings.samples}")
    centers = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    quats = np.asarray(orientations, dtype=np.float64).reshape(-1, 4)
    if len(centers) != len(quats) or not len(centers):
        raise ValueError(f"{len(centers)} positions but {len(quats)} orientations (need the same, >= 1)")
    r = float(ball.radius)
    rig = lights or default_rig()
    wins = [_window(c, r, K) for c in centers]
    seen = [w for w in wins if w is not None]
    ball_box = functools.reduce(Window.union, seen) if seen else None

    stage = None
    if scene_depth is None and scene_mesh is not None:
        scene_depth = mesh_scene_depth(K, scene_mesh, settings.platform)
        stage = _get_stage(settings.platform)
    crop = BallCrop.empty()
    if ball_box is not None:
        stage = stage or _get_stage(settings.platform)
        crop = _render_ball(stage, K, centers, quats, wins, ball_box, scene_depth, ball, s, rig,
                            settings.platform)
    return crop, shadow_layer(K, centers, r, settings, rig, scene_depth)


def shadow_layer(K: Intrinsics, positions, radius: float, settings: RenderSettings, lights: LightRig,
                 scene_depth: SceneDepth | None) -> ShadowCrop:
    """The shadow matte of one output frame: the ball (``radius`` m) at the N sub-frame ``positions`` (N, 3),
    lit by ``lights``, on ``scene_depth``; empty without a scene or with ``settings.shadow`` off.

    :func:`render_frame`'s shadow, in NumPy alone (no GL): a process that renders the ball elsewhere
    (``render.process``) computes it itself, the same bits."""
    centers = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(centers).all(axis=1)
    if not (settings.shadow and scene_depth is not None and finite.any()):
        return ShadowCrop.empty()
    r = float(radius)
    light_angle = shadows.light_half_angle(settings.shadow_softness)
    probe = scene_depth.probe
    shadow_box = shadows.shadow_window(K, centers[finite], r, lights.to_light, light_angle, probe.z, probe.K)
    if shadow_box is None:
        return ShadowCrop.empty()
    # One sample per pixel: the shadow is soft by construction (its penumbra spans
    # pixels), so supersampling it would cost s^2 for edges no one sees.
    x0, y0 = shadow_box.x0, shadow_box.y0
    P, N, valid = scene_depth.receivers(K, shadow_box)
    acc = np.zeros(P.shape[:2], np.float32)
    for c in centers:
        acc += shadows.shadow_matte(P, N, valid, c, r, lights, light_angle) if np.isfinite(c).all() else 1.0
    return _tight(acc / len(centers), x0, y0)


def _tight(matte: np.ndarray, x0: int, y0: int) -> ShadowCrop:
    """The crop of ``matte`` (h, w) at (x0, y0) to where it is below 1 (both terms reach exactly 0 at their
    edges), so what is kept per frame, and composited, is the shadow, not the window it was looked for in."""
    rows = np.flatnonzero((matte < 1.0).any(axis=1))
    if not rows.size:
        return ShadowCrop.empty()
    cols = np.flatnonzero((matte[rows[0]:rows[-1] + 1] < 1.0).any(axis=0))
    return ShadowCrop(np.ascontiguousarray(matte[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]),
                      x0 + int(cols[0]), y0 + int(rows[0]))


def _render_ball(stage: _Stage, K: Intrinsics, centers, quats, wins, ball_box: Window,
                 scene: SceneDepth | None, ball: Ball, s: int, rig: LightRig, platform: str) -> BallCrop:
    """The N sub-frames of the ball, each in its own window, cut by the scene and averaged in linear light."""
    alpha = np.zeros((ball_box.h, ball_box.w))
    premult = np.zeros((ball_box.h, ball_box.w, 3))
    zsum = np.zeros((ball_box.h, ball_box.w))
    r = float(ball.radius)
    stage.set_lights(rig)
    for c, q, win in zip(centers, quats, wins):
        if win is None:
            continue
        pose = np.eye(4)
        pose[:3, :3] = quaternion_matrix(q)
        pose[:3, 3] = c
        radius_px = max(K.fx, K.fy) * s * r / math.sqrt(max(c[2] ** 2 - r * r, 1e-12))
        mesh = stage.set_ball(ball, sphere_segments(radius_px), pose)
        # The ball alone is in view, so the depth range only needs to hold it: tight, for precision.
        znear = float(np.clip(0.5 * (c[2] - r), 1e-3, 0.1))
        cover, rgb, ball_z = stage.ball_color(K, win, s, mesh, znear, float(c[2] + 2.0 * r + 0.01), platform)
        # MSAA edge samples can be partly covered yet carry no depth; give them the centre's.
        z = np.where(ball_z > 0, ball_z, np.float32(c[2]))
        if scene is not None:
            cover = cover * (1.0 - scene.hidden(K, win, s, z, OCCLUSION_TOLERANCE * z + 0.002))
        rows, cols = win.slices(ball_box)
        alpha[rows, cols] += block_mean(cover, s)
        premult[rows, cols] += block_mean(rgb * cover[..., None], s)
        zsum[rows, cols] += block_mean(z * cover, s)
    seen = alpha > 0
    safe = np.where(seen, alpha, 1.0)
    rgba = np.concatenate([premult / safe[..., None], (alpha / len(centers))[..., None]], axis=-1) * seen[..., None]
    depth = np.where(seen, zsum / safe, 0.0)
    return BallCrop(np.clip(rgba, 0.0, 1.0).astype(np.float32), depth.astype(np.float32), ball_box.x0, ball_box.y0)


def render_ball(K: Intrinsics, position, orientation, ball: Ball, scene_mesh: SceneMesh = None,
                settings: RenderSettings = _DEFAULT_SETTINGS, *, lights: LightRig | None = None) -> BallLayer:
    """Render one still of the ball (no shadow, no blur) as a full-size layer.

    K: intrinsics of the photo. position: (3,) ball centre, camera-space metres.
    orientation: (4,) quaternion x, y, z, w (ball frame -> camera space).
    scene_mesh: (vertices (n, 3) camera-space metres, faces (m, 3) int) or None;
    it hides the ball where it is nearer, and is never drawn.
    Returns a BallLayer of K.height x K.width. A ball wholly outside the view
    or behind the camera gives an empty layer (no GL work).
    Raises BackendUnavailable (with the fix) when no GL platform works.
    A full-size layer costs ~5 ms to allocate at 1080p; ``render_ball_crop``
    returns only the window.
    """
    return render_ball_crop(K, position, orientation, ball, scene_mesh, settings, lights=lights).paste(
        K.width, K.height)


def render_ball_crop(K: Intrinsics, position, orientation, ball: Ball, scene_mesh: SceneMesh = None,
                     settings: RenderSettings = _DEFAULT_SETTINGS, *, lights: LightRig | None = None) -> BallCrop:
    """``render_ball`` without the paste: the rendered window and where it sits in the photo."""
    crop, _ = render_frame(K, [position], [orientation], ball, scene_mesh, replace(settings, shadow=False),
                           lights=lights)
    return crop


def render_ball_sequence(K: Intrinsics, positions: np.ndarray, orientations: np.ndarray, ball: Ball,
                         scene_mesh: SceneMesh = None, settings: RenderSettings = _DEFAULT_SETTINGS, *,
                         lights: LightRig | None = None) -> Iterator[BallLayer]:
    """Yield one BallLayer per frame for positions (T, 3) metres and orientations (T, 4) xyzw.

    A generator, so a long clip at 4K does not hold every full-size layer at once.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    orientations = np.asarray(orientations, dtype=np.float64).reshape(-1, 4)
    if len(positions) != len(orientations):
        raise ValueError(f"{len(positions)} positions but {len(orientations)} orientations")
    for p, q in zip(positions, orientations):
        yield render_ball(K, p, q, ball, scene_mesh, settings, lights=lights)
