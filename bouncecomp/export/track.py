"""``--track``: the ball as a 2D track, ``<stem>_track.csv`` and ``<stem>_track.jsx`` (After Effects).

CSV columns, one row per output frame::

    frame      the frame number (--start-frame on)
    x, y       the ball's centre in pixels from the image's top-left corner, y down (the top-left
               pixel's centre is 0.5, 0.5: After Effects' layer coordinates); empty when the
               centre is at or behind the camera
    radius     apparent radius in pixels
    visible    1 when any of the ball is seen in the frame (after occlusion when rendered)
    contact    1 on a frame where the ball touches the scene

The JSX, run from File > Scripts > Run Script File on a comp of the photo's size and frame
rate (the active comp, or a new one), adds a null "<stem> ball" with one position key and one
scale key per frame: scale = the ball's diameter in percent of the null's 100-pixel square, so
the null's outline covers the ball. Frame k is at comp time (k - first frame) / fps.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..workers import atomic_write

HEADER = ("frame", "x", "y", "radius", "visible", "contact")


def track_rows(shot) -> list[tuple]:
    """(frame, x, y, radius, visible, contact) per output frame; x, y are None off the image plane."""
    track = shot.track()
    start = shot.config.export.start_frame
    rows = []
    for i in range(len(shot.frames)):
        u, v = track["uv"][i]
        visible = shot.seen(i) if shot.ball else bool(track["in_view"][i])
        ok = bool(np.isfinite([u, v]).all())
        rows.append((start + i, round(float(u) + 0.5, 3) if ok else None, round(float(v) + 0.5, 3) if ok else None,
                     round(float(track["radius_px"][i]), 3), int(visible), int(bool(shot.frames.contacts[i]))))
    return rows


def _csv(rows: list[tuple]) -> str:
    buf = io.StringIO()
    buf.write(",".join(HEADER) + "\n")
    for r in rows:
        buf.write(",".join("" if x is None else (f"{x:g}" if isinstance(x, float) else str(x)) for x in r) + "\n")
    return buf.getvalue()


def _jsx(rows: list[tuple], stem: str, width: int, height: int, fps: float, start: int) -> str:
    name = f"{stem} ball".replace("\\", "\\\\").replace('"', '\\"')
    keys = "\n".join(f"    k({f}, {x:g}, {y:g}, {2 * r:g});" for f, x, y, r, _, _ in rows if x is not None)
    return f"""// bouncecomp: the ball's 2D track as a null. Run on a comp of {width}x{height} at {fps:g} fps.
(function () {{
  var W = {width}, H = {height}, FPS = {fps!r}, FIRST = {start};
  var comp = app.project.activeItem;
  if (!(comp && comp instanceof CompItem)) {{
    comp = app.project.items.addComp("{name}", W, H, 1, {max(len(rows), 1)} / FPS, FPS);
  }} else if (comp.width !== W || comp.height !== H || Math.abs(comp.frameRate - FPS) > 1e-3) {{
    alert("bouncecomp: this comp is " + comp.width + "x" + comp.height + " at " + comp.frameRate +
          " fps; the track is for " + W + "x" + H + " at " + FPS + " fps.");
  }}
  app.beginUndoGroup("bouncecomp track");
  var nul = comp.layers.addNull();
  nul.name = "{name}";
  var xf = nul.property("ADBE Transform Group");
  var pos = xf.property("ADBE Position"), scl = xf.property("ADBE Scale");
  // k(frame, x, y, diameter in pixels): one position and one scale key
  function k(frame, x, y, d) {{
    var t = (frame - FIRST) / FPS;
    pos.setValueAtTime(t, [x, y]);
    scl.setValueAtTime(t, [d, d]);
  }}
{keys}
  app.endUndoGroup();
}})();
"""


def write_track(shot, folder: Path, stem: str) -> list[dict]:
    """Write ``<stem>_track.csv`` and ``<stem>_track.jsx`` into ``folder``; return their "outputs" entries."""
    K, ex = shot.intrinsics, shot.config.export
    rows = track_rows(shot)
    atomic_write(folder / f"{stem}_track.csv", _csv(rows).encode())
    atomic_write(folder / f"{stem}_track.jsx", _jsx(rows, stem, K.width, K.height, ex.fps, ex.start_frame).encode())
    info = {"frame_count": len(rows), "first_frame": ex.start_frame, "fps": ex.fps}
    return [{"pass": "track", "path": f"{stem}_track.csv", "format": "csv", "columns": list(HEADER),
             "pixels": "from the top-left corner, y down; the top-left pixel's centre is (0.5, 0.5)", **info},
            {"pass": "track", "path": f"{stem}_track.jsx", "format": "jsx", "application": "After Effects",
             "size": [K.width, K.height], **info}]
