"""``--nuke``: ``<stem>_camera.chan`` and ``<stem>_ball.chan``, Nuke's text channel files.

One line per frame, space separated::

    camera.chan   frame  tx ty tz  rx ry rz  vfov
    ball.chan     frame  tx ty tz  rx ry rz

In Nuke's 3D frame, which is export/world.py's world: Y up, right-handed, metres, the
camera looking down its -Z. Rotations are in degrees for Nuke's default rotation order
ZXY (about Z first, then X, then Y: R = Ry Rx Rz), unwrapped so consecutive frames never
jump by 360. The last column of the camera file is its vertical field of view in degrees,
which Nuke turns into a focal length through the Camera's vertical aperture: set the
Camera's focal length, horizontal and vertical aperture to the values in trajectory.json
("nuke" entry of "outputs") before importing the file (the README says how).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..workers import atomic_write
from .world import CV_TO_GL, film_back, quat_xyzw_to_matrix, world_frame


def nuke_euler(m: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations -> (n, 3) degrees rx, ry, rz for Nuke's ZXY order (R = Ry Rx Rz), unwrapped in time."""
    from scipy.spatial.transform import Rotation

    ry, rx, rz = Rotation.from_matrix(np.asarray(m, dtype=np.float64).reshape(-1, 3, 3)).as_euler("YXZ").T
    return np.degrees(np.unwrap(np.stack([rx, ry, rz], axis=1), axis=0))


def _lines(frames, translate: np.ndarray, rotate: np.ndarray, extra: np.ndarray | None = None) -> str:
    cols = [np.asarray(translate), np.asarray(rotate)]
    if extra is not None:
        cols.append(np.asarray(extra).reshape(-1, 1))
    table = np.concatenate(cols, axis=1)
    return "".join(f"{f} " + " ".join(f"{x:.6f}" for x in row) + "\n" for f, row in zip(frames, table))


def write_chan(shot, folder: Path, stem: str) -> list[dict]:
    """Write the two .chan files into ``folder``; return their "outputs" entries."""
    K, geo, fr, ex = shot.intrinsics, shot.geometry, shot.frames, shot.config.export
    world = world_frame(geo.gravity, geo.floor)
    n = len(fr)
    frames = [ex.start_frame + i for i in range(n)]
    film = film_back(K)
    cam = world.rotation @ CV_TO_GL
    cam_rot = np.repeat(nuke_euler(cam[None]), n, axis=0)
    atomic_write(folder / f"{stem}_camera.chan",
                 _lines(frames, np.repeat(world.translation[None], n, axis=0), cam_rot,
                        np.full(n, film.vertical_fov_deg)).encode())
    ball_rot = nuke_euler(world.rotations(quat_xyzw_to_matrix(fr.orientation))) if n else np.zeros((0, 3))
    atomic_write(folder / f"{stem}_ball.chan", _lines(frames, world.points(fr.position), ball_rot).encode())
    # Nuke's window translate is in units of half the image width, both ways; 0 for a centred principal point.
    win = [round(-2.0 * film.horizontal_offset_mm / film.horizontal_aperture_mm, 6),
           round(-2.0 * film.vertical_offset_mm / film.horizontal_aperture_mm, 6)]
    camera = {"focal_mm": round(film.focal_mm, 6), "haperture_mm": round(film.horizontal_aperture_mm, 6),
              "vaperture_mm": round(film.vertical_aperture_mm, 6), "vertical_fov_deg": round(film.vertical_fov_deg, 6),
              "win_translate": win, "rot_order": "ZXY", "format": [K.width, K.height]}
    info = {"frame_count": n, "first_frame": ex.start_frame, "fps": ex.fps,
            "frame": "Y up, right-handed, metres; the camera looks down -Z", "rot_order": "ZXY"}
    return [{"pass": "nuke", "path": f"{stem}_camera.chan", "format": "chan",
             "columns": ["frame", "tx", "ty", "tz", "rx", "ry", "rz", "vfov"], "camera": camera, **info},
            {"pass": "nuke", "path": f"{stem}_ball.chan", "format": "chan",
             "columns": ["frame", "tx", "ty", "tz", "rx", "ry", "rz"], **info}]
