"""Run inside Blender's Python (the bpy module of `make test-blender`), not by pytest.

    .venv-blender/bin/python tests/blender_check.py SHOT.usd OUT.json WIDTH HEIGHT FRAME [FRAME ...]

Imports the USD into an empty Blender scene the way an artist would (File > Import > USD, default
options), sets the render resolution to the photo's, and writes to OUT.json, per frame asked for:
the ball's location in Blender's world (Z up) and its projection through the imported camera
(bpy_extras.object_utils.world_to_camera_view: (0, 0) the bottom-left corner of the frame,
(1, 1) the top-right); plus what was imported (objects, the camera's lens and sensor, the frame
range). tests/test_blender.py compares them with trajectory.json.
"""
import json
import sys

import bpy
from bpy_extras.object_utils import world_to_camera_view


def main(argv):
    usd, out, width, height, *frames = argv
    width, height, frames = int(width), int(height), [int(f) for f in frames]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.usd_import(filepath=usd)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    objects = {o.name: {"type": o.type, "parent": o.parent.name if o.parent else None} for o in bpy.data.objects}
    # The importer may keep /World/Ball (an Xform) and its Sphere as two objects, or merge them.
    ball = bpy.data.objects.get("Ball") or bpy.data.objects.get("Sphere")
    cams = [o for o in bpy.data.objects if o.type == "CAMERA"]
    report = {"import": sorted(result), "objects": objects, "frame_start": scene.frame_start,
              "frame_end": scene.frame_end, "fps": scene.render.fps / scene.render.fps_base, "frames": []}
    if ball is None or not cams:
        json.dump(report, open(out, "w"))
        return
    cam = cams[0]
    report["camera"] = {"name": cam.name, "lens": cam.data.lens, "sensor_width": cam.data.sensor_width,
                        "sensor_height": cam.data.sensor_height, "sensor_fit": cam.data.sensor_fit,
                        "shift_x": cam.data.shift_x, "shift_y": cam.data.shift_y}
    report["ball"] = ball.name
    for f in frames:
        scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        b, c = ball.evaluated_get(dg), cam.evaluated_get(dg)
        loc = b.matrix_world.translation
        ndc = world_to_camera_view(scene, c, loc)
        report["frames"].append({"frame": f, "location": list(loc), "view": list(ndc)})
    json.dump(report, open(out, "w"), indent=1)


if __name__ == "__main__":
    main(sys.argv[1:])
