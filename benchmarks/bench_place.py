"""Redraw latency of ``bouncecomp place``: how long a POST /trajectory takes, per --resim mode.

    .venv/bin/python benchmarks/bench_place.py [--photo PATH] [--depth PATH] [--depth-backend auto]
        [--requests 30] [--modes off,full] [--seed 0]

A real server on 127.0.0.1 (in this process) with the scene of the photo (default: the example
living room, 1280x720, estimated depth: what a user gets without --depth) answers ``--requests``
throws per mode: seeded random starts on the photo, aims and speeds, as a person pointing would
send them. The time is the client's, from sending the request to the parsed reply (the page adds
a canvas redraw of a few ms). Reports the median and the 90th percentile, and the scene's one-off
cost at start. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import http.client
import json
import random
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--photo", type=Path, default=REPO / "examples" / "livingroom.png")
    ap.add_argument("--depth", type=Path, default=None, help="a depth file (default: estimate it)")
    ap.add_argument("--depth-backend", default=None)
    ap.add_argument("--requests", type=int, default=30)
    ap.add_argument("--modes", default="off,full")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from bouncecomp.cli import _SHOT_PARAMS, build_config
    from bouncecomp.place.server import PlaceSession, make_server

    options = {p.name: p.default for p in _SHOT_PARAMS}
    options.update(depth=args.depth, depth_backend=args.depth_backend)
    t0 = time.perf_counter()
    session = PlaceSession(args.photo, options, lambda o: build_config(o, args.photo)[0],
                           Path(tempfile.mkdtemp(prefix="bench_place-")))
    scene_s = time.perf_counter() - t0
    server = make_server(session)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    port = server.server_address[1]
    W, H = session.scene.photo.width, session.scene.photo.height
    print(f"{args.photo.name} {W}x{H}, depth {session.scene.depth_backend}, "
          f"{len(session.scene.geometry.faces)} triangles; scene estimated once in {scene_s:.1f} s")

    def post(body: dict) -> tuple[float, int, dict]:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
        t = time.perf_counter()
        conn.request("POST", f"/trajectory?token={session.token}", json.dumps(body),
                     {"Content-Type": "application/json"})
        r = conn.getresponse()
        data = json.loads(r.read())
        dt = time.perf_counter() - t
        conn.close()
        return dt, r.status, data

    print(f"{'mode':<6} {'n':>3} {'median ms':>10} {'p90 ms':>8} {'max ms':>8} {'server median ms':>17} refused")
    for mode in args.modes.split(","):
        rng = random.Random(args.seed)
        post({"resim": mode, "speed": 1.0})  # warm-up: imports, the networks' weights
        times, server_ms, refused = [], [], 0
        for _ in range(args.requests):
            start = [rng.randrange(W // 8, W - W // 8), rng.randrange(H // 8, H // 2)]
            aim = [start[0] + rng.randrange(-W // 4, W // 4), start[1] + rng.randrange(-H // 8, H // 8)]
            body = {"start": start, "aim": aim, "speed": round(rng.uniform(0.5, 5.0), 1), "resim": mode}
            dt, status, data = post(body)
            if status != 200:  # e.g. a start the scene is nearer than the ball: still a redraw (the message)
                refused += 1
            times.append(1000 * dt)
            server_ms.append(data.get("ms", 1000 * dt))
        q = statistics.quantiles(times, n=10)
        print(f"{mode:<6} {len(times):>3} {statistics.median(times):>10.0f} {q[8]:>8.0f} {max(times):>8.0f} "
              f"{statistics.median(server_ms):>17.0f} {refused}")
    server.shutdown()
    session.close()


if __name__ == "__main__":
    main()
