"""A procedural room as a pyrender scene, rendered to RGB and metric depth through OpenCV intrinsics.

One ``RoomScene`` per room, reused for every view of it: the meshes and
textures go to the GPU once, each view only moves the camera. Parts are merged
into one primitive per textured material, and every flat-coloured part into a
few primitives coloured per vertex, so a furnished room is ~15 draw calls
(pyrender's cost per draw call, not per triangle, dominates on llvmpipe).

Determinism: pyrender keeps mesh nodes in a set (ordered by object address,
which changes from run to run) and sorts them by the distance of their pose from
the camera; with every pose at the origin that sort ties and the draw order,
hence which of two coincident faces wins, changes between runs. Each mesh node is
therefore posed ``DRAW_ORDER_STEP`` metres lower than the one before (its vertices
raised as much), which makes the sort strict for any camera above the floor. The
rig has one light of each kind, so no sum over lights depends on set order either.

Uses the process's one renderer (``render.context.get_renderer``).
"""
from __future__ import annotations

import numpy as np

from ..camera import Intrinsics
from ..render.composite import srgb_to_linear
from ..render.context import get_renderer, import_pyrender
from . import textures as tx
from .records import Material, Room
from .shapes import part_mesh

SHADOW_MAP_SIZE = 1024
"""Pixels per side of a spot light's shadow map: pyrender's 2048 costs ~15 ms more a light than 1024 on
llvmpipe, and 1024 keeps furniture shadows crisp at the data set's 160x120."""
ZNEAR, ZFAR = 0.05, 50.0
DRAW_ORDER_STEP = 1e-3
"""Metres between the poses of consecutive mesh nodes (see the module docstring)."""


def set_shadow_map_size(pyrender, size: int) -> None:
    """pyrender sizes every shadow map by a module constant, read both when the map is made
    (``light.py``) and when its viewport is set (``renderer.py``); both must change together.

    A pyrender work-around: it belongs with the others in ``render/context.py``.
    """
    import pyrender.light as light_mod
    import pyrender.renderer as renderer_mod

    light_mod.SHADOW_TEX_SZ = int(size)
    renderer_mod.SHADOW_TEX_SZ = int(size)


def material_texture(mat: Material) -> np.ndarray | None:
    """(S, S, 3) uint8 sRGB texture of a material, or None for a flat colour; a function of the material only."""
    if mat.pattern is None:
        return None
    rng = np.random.default_rng(mat.texture_seed)
    if mat.pattern == "sky":
        return tx.sky(rng)
    if mat.pattern == "tiles":
        return tx.tiles(rng, mat.colour, checker=mat.colour2)
    return tx.GENERATORS[mat.pattern](rng, mat.colour)


# Flat-coloured parts are drawn in a handful of primitives, one per roughness band.
_ROUGHNESS_BANDS = (0.3, 0.55, 0.8, 0.95)


def _band(roughness: float) -> float:
    return min(_ROUGHNESS_BANDS, key=lambda r: abs(r - roughness))


class RoomScene:
    """The pyrender scene of one room: meshes, lights, ambient; a camera added per render."""

    def __init__(self, room: Room, platform: str = "auto"):
        pr = import_pyrender(platform)
        set_shadow_map_size(pr, SHADOW_MAP_SIZE)
        self.pr = pr
        self.room = room
        self.scene = pr.Scene(bg_color=(0.0, 0.0, 0.0, 1.0), ambient_light=room.ambient)
        groups: dict[tuple, list] = {}
        for part in room.parts:
            mat = room.materials[part.material]
            if mat.pattern is None and mat.emissive is None:
                key = ("flat", _band(mat.roughness), mat.metallic > 0.5)
            else:
                key = ("mat", part.material)
            groups.setdefault(key, []).append(part)
        for k, (key, parts) in enumerate(groups.items()):
            lift = DRAW_ORDER_STEP * k
            pose = np.eye(4)
            pose[1, 3] = -lift
            self.scene.add(self._mesh(key, parts, lift), pose=pose)
        for light in room.lights:
            colour = tuple(float(c) for c in light.colour)
            if light.kind == "spot":
                node = pr.SpotLight(color=colour, intensity=light.intensity, innerConeAngle=light.inner,
                                    outerConeAngle=light.outer)
            else:
                node = pr.PointLight(color=colour, intensity=light.intensity)
            self.scene.add(node, pose=_light_pose(light.position, light.direction))
        self._camera_node = None

    def _mesh(self, key, parts, lift: float = 0.0):
        pr = self.pr
        positions, normals, uvs, colours, faces = [], [], [], [], []
        offset = 0
        flat = key[0] == "flat"
        mat = None if flat else self.room.materials[key[1]]
        for part in parts:
            pos, nrm, uv, f = part_mesh(part, stretch=bool(mat is not None and mat.stretch))
            if mat is not None and not mat.stretch:
                uv = uv / np.asarray(mat.tile_m)
            positions.append(pos + [0.0, lift, 0.0])
            normals.append(nrm)
            uvs.append(uv)
            if flat:
                lin = srgb_to_linear(np.asarray(self.room.materials[part.material].colour))
                colours.append(np.tile(np.r_[lin, 1.0], (len(pos), 1)))
            faces.append(f + offset)
            offset += len(pos)
        kwargs = dict(positions=np.concatenate(positions).astype(np.float32),
                      normals=np.concatenate(normals).astype(np.float32),
                      texcoord_0=np.concatenate(uvs).astype(np.float32),
                      indices=np.concatenate(faces).astype(np.uint32))
        if flat:
            kwargs["color_0"] = np.concatenate(colours).astype(np.float32)
            material = pr.MetallicRoughnessMaterial(baseColorFactor=(1.0, 1.0, 1.0, 1.0), roughnessFactor=key[1],
                                                    metallicFactor=0.8 if key[2] else 0.0)
        else:
            image = material_texture(mat)
            wrap = pr.constants.GLTF.CLAMP_TO_EDGE if mat.stretch else pr.constants.GLTF.REPEAT
            texture = None if image is None else pr.Texture(source=image, source_channels="RGB",
                                                            sampler=pr.Sampler(wrapS=wrap, wrapT=wrap))
            emissive = mat.emissive
            if emissive is not None:
                # pyrender applies emissiveFactor twice (factor * texture * factor): pass its square root.
                emissive = tuple(float(np.sqrt(max(e, 0.0))) for e in emissive)
            if emissive is not None and texture is not None:
                material = pr.MetallicRoughnessMaterial(baseColorFactor=(0.0, 0.0, 0.0, 1.0), emissiveFactor=emissive,
                                                        emissiveTexture=texture, roughnessFactor=1.0,
                                                        metallicFactor=0.0)
            else:
                flat = tuple(float(c) for c in srgb_to_linear(np.asarray(mat.colour))) + (1.0,)
                base = (1.0, 1.0, 1.0, 1.0) if texture is not None else flat
                material = pr.MetallicRoughnessMaterial(baseColorFactor=base, baseColorTexture=texture,
                                                        roughnessFactor=mat.roughness, metallicFactor=mat.metallic,
                                                        emissiveFactor=emissive)
        return pr.Mesh([pr.Primitive(material=material, **kwargs)])

    def render(self, K: Intrinsics, cam_to_room: np.ndarray, *, shadows: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Render one view.

        ``cam_to_room``: (4, 4) pose of the OpenCV camera (x right, y down, z forward) in the room frame.
        Returns ((H, W, 3) uint8 RGB as pyrender encodes it (gamma 2.2), (H, W) float32 depth along
        the camera's +z in metres, 0 where no surface was hit).
        """
        pr = self.pr
        if self._camera_node is not None:
            self.scene.remove_node(self._camera_node)
        cam = pr.IntrinsicsCamera(K.fx, K.fy, K.cx + 0.5, K.cy + 0.5, znear=ZNEAR, zfar=ZFAR)
        pose = np.asarray(cam_to_room, dtype=np.float64) @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV -> OpenGL axes
        self._camera_node = self.scene.add(cam, pose=pose)
        self.scene.main_camera_node = self._camera_node
        flags = pr.RenderFlags.SHADOWS_SPOT if shadows else pr.RenderFlags.NONE
        color, depth = get_renderer(K.width, K.height).render(self.scene, flags)
        return np.ascontiguousarray(color[..., :3]), np.asarray(depth, dtype=np.float32)


def _light_pose(position, direction) -> np.ndarray:
    """(4, 4) pose whose -z axis points along ``direction`` (pyrender lights shine down their -z)."""
    from ..render.lighting import direction_pose

    pose = direction_pose(tuple(direction))
    pose[:3, 3] = position
    return pose
