"""``--usd``: the shot as one USD stage, ``<stem>.usd``, for a 3D package (Houdini, Maya, Blender, usdview).

    /World                  Xform; the stage is Y up, metres (metersPerUnit 1), one time code per frame
    /World/Camera           Camera reproducing the photo's intrinsics; bouncecomp:backplate = the photo
    /World/Scene            purpose "proxy", bouncecomp:holdout = true: the scene the ball bounced on,
        Mesh                  to use as a shadow catcher / holdout, never to render as it is
        Floor               the floor plane (when the shot found one), 40 m square
    /World/Ball             Xform, translate + orient sampled at every frame
        Sphere              the preset's radius and display colour

The world frame is export/world.py's. Time code = frame number (--start-frame), so the
stage's range matches the image sequences. The resolved shot settings are in the
layer's customLayerData under "bouncecomp".
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import BackendUnavailable
from .world import film_back, quat_xyzw_to_matrix, world_frame

MAX_TRIANGLES = 40000
"""Most triangles of the scene mesh written (a denser mesh is clustered down to this)."""
FLOOR_HALF_SIZE = 20.0
"""Half the side of the floor quad in metres."""


def import_usd():
    """pxr's modules, or the one-line install hint."""
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError:
        raise BackendUnavailable("USD output (--usd)", "Install it with `pip install usd-core` "
                                 "(or `pip install 'bouncecomp[usd]'`).") from None
    return Gf, Sdf, Usd, UsdGeom, Vt


def cluster_mesh(vertices: np.ndarray, faces: np.ndarray, max_triangles: int = MAX_TRIANGLES
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) vertices and (m, 3) faces -> a mesh of at most ``max_triangles`` by vertex clustering.

    Vertices in one cubic cell (grown until the budget is met) merge into their mean; triangles
    that collapse are dropped. A mesh within the budget is returned as it is.
    """
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    if len(f) <= max_triangles:
        return v, f
    edge = np.linalg.norm(v[f[:, 1]] - v[f[:, 0]], axis=1)
    cell = float(np.median(edge)) * 1.5
    while True:
        keys = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
        _, label = np.unique(keys, axis=0, return_inverse=True)
        label = label.reshape(-1)
        k = label.max() + 1
        merged = np.zeros((k, 3))
        np.add.at(merged, label, v)
        merged /= np.bincount(label, minlength=k)[:, None]
        g = label[f]
        g = g[(g[:, 0] != g[:, 1]) & (g[:, 1] != g[:, 2]) & (g[:, 0] != g[:, 2])]
        g = np.unique(g, axis=0)
        if len(g) <= max_triangles:
            used = np.unique(g)
            remap = np.full(k, -1, dtype=np.int64)
            remap[used] = np.arange(len(used))
            return merged[used], remap[g]
        cell *= 1.25


METERS_PER_UNIT = 1.0
LENS_UNITS_PER_MM = 1e-3 / (0.1 * METERS_PER_UNIT)
"""USD camera lens values (tenths of a scene unit) per millimetre."""


def _matrix(Gf, m: np.ndarray):
    """A column-vector (4, 4) transform -> Gf.Matrix4d (USD multiplies row vectors: the transpose)."""
    return Gf.Matrix4d(*[float(x) for x in np.asarray(m, dtype=np.float64).T.ravel()])


def write_usd(shot, path: Path) -> dict:
    """Write ``shot`` as a USD stage at ``path``; return its trajectory.json "outputs" entry."""
    from scipy.spatial.transform import Rotation

    Gf, Sdf, Usd, UsdGeom, Vt = import_usd()
    cfg, K, geo, fr = shot.config, shot.intrinsics, shot.geometry, shot.frames
    start, n, fps = cfg.export.start_frame, len(shot.frames), float(cfg.export.fps)
    world = world_frame(geo.gravity, geo.floor)

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, METERS_PER_UNIT)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(start + max(n - 1, 0))
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().customLayerData = {"bouncecomp": {
        "version": __version__, "photo": str(cfg.photo), "fps": fps, "start_frame": start, "frame_count": n,
        "intrinsics": json.dumps(K.to_dict()), "shot": json.dumps(cfg.to_dict()),
        "world": "Y up, metres; origin on the floor below the camera; the camera looks down -Z"}}

    film = film_back(K)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    # UsdGeomCamera's lens and film back are in tenths of a scene unit (millimetres only when a
    # unit is a centimetre); Blender and Houdini read them so. With metres: millimetres / 100.
    lens = LENS_UNITS_PER_MM
    cam.CreateFocalLengthAttr(film.focal_mm * lens)
    cam.CreateHorizontalApertureAttr(film.horizontal_aperture_mm * lens)
    cam.CreateVerticalApertureAttr(film.vertical_aperture_mm * lens)
    cam.CreateHorizontalApertureOffsetAttr(film.horizontal_offset_mm * lens)
    cam.CreateVerticalApertureOffsetAttr(film.vertical_offset_mm * lens)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 10000.0))
    cam.AddTransformOp().Set(_matrix(Gf, world.camera_matrix))
    prim = cam.GetPrim()
    prim.CreateAttribute("bouncecomp:backplate", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(str(cfg.photo)))
    prim.CreateAttribute("bouncecomp:resolution", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(K.width, K.height))

    scene = UsdGeom.Scope.Define(stage, "/World/Scene")
    scene.CreatePurposeAttr(UsdGeom.Tokens.proxy)
    scene.GetPrim().CreateAttribute("bouncecomp:holdout", Sdf.ValueTypeNames.Bool).Set(True)
    scene.GetPrim().SetDocumentation("The reconstructed scene: a holdout / shadow catcher for the ball.")
    v, f = cluster_mesh(geo.vertices, geo.faces)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Scene/Mesh")
    pts = world.points(v) if len(v) else np.zeros((0, 3))
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.reshape(-1).astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if len(pts):
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([pts.min(0), pts.max(0)]).astype(np.float32)))
    if geo.floor is not None:
        nrm = np.asarray(geo.floor.normal, dtype=np.float64)
        centre = -float(geo.floor.offset) * nrm  # the floor point nearest the camera
        a = np.cross(nrm, [1.0, 0.0, 0.0] if abs(nrm[0]) < 0.9 else [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a)
        b = np.cross(nrm, a)
        s = FLOOR_HALF_SIZE
        quad = world.points(centre + np.array([-a - b, a - b, a + b, -a + b]) * s)
        floor = UsdGeom.Mesh.Define(stage, "/World/Scene/Floor")
        floor.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(quad.astype(np.float32)))
        floor.CreateFaceVertexCountsAttr([4])
        # wound so that its normal points up, as the scene mesh's face the camera
        up = world.rotation @ nrm
        order = [0, 1, 2, 3] if np.cross(quad[1] - quad[0], quad[2] - quad[0]) @ up > 0 else [0, 3, 2, 1]
        floor.CreateFaceVertexIndicesAttr(order)
        floor.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)

    ball = UsdGeom.Xform.Define(stage, "/World/Ball")
    translate = ball.AddTranslateOp()
    orient = ball.AddOrientOp()
    positions = world.points(fr.position)
    rot = Rotation.from_matrix(world.rotations(quat_xyzw_to_matrix(fr.orientation))).as_quat()  # xyzw
    for i in range(n):
        t = Usd.TimeCode(start + i)
        translate.Set(Gf.Vec3d(*positions[i].tolist()), t)
        x, y, z, w = rot[i].tolist()
        orient.Set(Gf.Quatf(w, x, y, z), t)
    sphere = UsdGeom.Sphere.Define(stage, "/World/Ball/Sphere")
    r = float(cfg.ball.radius)
    sphere.CreateRadiusAttr(r)
    sphere.CreateExtentAttr([Gf.Vec3f(-r, -r, -r), Gf.Vec3f(r, r, r)])
    sphere.CreateDisplayColorAttr([Gf.Vec3f(*[float(c) for c in cfg.ball.color])])
    stage.GetRootLayer().Save()
    return {"pass": "usd", "path": path.name, "format": "usd", "up_axis": "Y", "meters_per_unit": 1.0,
            "time_codes": [start, start + max(n - 1, 0)], "triangles": int(len(f))}

