"""bouncecomp place: the throw as the page builds it is the CLI's, the API refuses what it must and
never falls over, and in headless Chromium the drawn path is /trajectory's and Render writes the
shot `bouncecomp render` writes, byte for byte."""
from __future__ import annotations

import base64
import http.client
import io
import json
import math
import os
import random
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from bouncecomp.camera import Intrinsics
from bouncecomp.cli import _SHOT_PARAMS, app, build_config
from bouncecomp.errors import InputError, ShotError
from bouncecomp.place import server as place_server
from bouncecomp.place.server import PlaceSession, command_line, make_server, number_text, throw_flags

from cdp import Browser, find_chromium
from conftest import REPO, default_sigint, plane_depth

CHROMIUM = find_chromium()
FAST = {"duration": 0.6, "fps": 10.0, "resim": "off"}


def options(**given) -> dict:
    """The shot options as the CLI hands them over (every flag not given), with ``given`` set."""
    opts = {p.name: p.default for p in _SHOT_PARAMS}
    opts.update(given)
    return opts


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> tuple[Path, Path]:
    """A 320x240 'room' (a wall over a floor) and its depth: a level camera 1.5 m above the floor."""
    d = tmp_path_factory.mktemp("room")
    rng = np.random.default_rng(0)
    img = np.zeros((240, 320, 3), np.uint8)
    img[:120] = (200, 190, 170)
    img[120:] = (120, 90, 60)
    Image.fromarray(np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)).save(d / "room.png")
    np.save(d / "room_depth.npy", plane_depth(Intrinsics.from_fov(320, 240, 60), (0, -1, 0), 1.5, far=6.0))
    return d / "room.png", d / "room_depth.npy"


def _session(photo, out, **given) -> PlaceSession:
    opts = options(**given)
    return PlaceSession(photo, opts, lambda o: build_config(o, photo)[0], out)


@pytest.fixture(scope="module")
def served(room, tmp_path_factory):
    """A session on the room and its server on a free port, in a thread: (session, server, base url)."""
    photo, depth = room
    session = _session(photo, tmp_path_factory.mktemp("out"), depth=depth, **FAST)
    server = make_server(session)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield session, server, f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()
    session.close()


def request(base: str, method: str, path: str, body=None, *, token: str | None, raw: bytes | None = None,
            headers: dict | None = None) -> tuple[int, dict | bytes]:
    u = base.split("//")[1]
    conn = http.client.HTTPConnection(u.split(":")[0], int(u.split(":")[1]), timeout=30)
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    query = "" if token is None else f"?token={token}"
    conn.request(method, path + query, body=data, headers={"Content-Type": "application/json", **(headers or {})})
    r = conn.getresponse()
    payload = r.read()
    conn.close()
    if r.getheader("Content-Type", "").startswith("application/json"):
        return r.status, json.loads(payload)
    return r.status, payload


# --- the throw from the page is the CLI's --------------------------------------------------------

def test_number_text_reads_back_as_the_same_float():
    for x in (640.0, 0.1, -3.25, 1e-7, 123456789.123, 5, math.inf):
        assert float(number_text(x)) == float(x)
    assert number_text(640.0) == "640" and number_text(2) == "2" and number_text(10 ** 400) == "inf"


def test_throw_flags_refuse_what_no_flag_carries():
    balls = ["tennis", "golf"]
    assert throw_flags({"start": [10, 20.5], "speed": 3, "ball": "golf"}, balls) == {
        "start": "10,20.5", "aim": None, "spin": None, "start_depth": None, "speed": 3.0, "ball": "golf",
        "resim": None}
    for body, where in (([1, 2], "JSON object"), ({"speeed": 1}, "unknown field 'speeed'"),
                        ({"start": [1]}, "--start"), ({"start": [1, "2"]}, "--start"),
                        ({"spin": [1, 2, True]}, "--spin"), ({"speed": "3"}, "--speed"),
                        ({"ball": "../my.toml"}, "--ball must be one of tennis, golf"), ({"resim": 3}, "--resim")):
        with pytest.raises(InputError, match=re.escape(where)):
            throw_flags(body, balls)


def test_command_line_quotes_and_spells_flags(tmp_path):
    line = command_line(Path("my photo.jpg"), Path("out"), options(spin="-1,0,2", shadow=False, fov=70.0, seed=3))
    assert shlex.split(line)[:5] == ["bouncecomp", "render", "my photo.jpg", "--out", "out"]
    assert "--spin=-1,0,2" in line and "--no-shadow" in line and "--fov 70" in line and "--seed 3" in line
    assert "--debug" not in line and "--variants" not in line


def test_page_config_is_the_cli_config(room, tmp_path, monkeypatch):
    """What the page renders is what its command line renders: the same ShotConfig."""
    photo, depth = room
    session = _session(photo, tmp_path / "out", depth=depth, fov=70.0, shadow=False, seed=3, ball="basketball",
                       **FAST)
    try:
        body = {"start": [100, 80], "aim": [200.5, 60], "start_depth": 1.25, "speed": 2.5, "spin": [-3, 0, 1.5],
                "ball": "golf", "resim": "traj"}
        cfg, line = session.config_of(body)
        seen = {}

        def fake_compose(path, c, **kwargs):
            seen["cfg"] = c
            raise ShotError("captured")

        monkeypatch.setattr("bouncecomp.pipeline.compose", fake_compose)
        r = CliRunner().invoke(app, shlex.split(line)[1:])
        assert "captured" in r.output, r.output
        assert seen["cfg"] == cfg
        assert cfg.ball.name == "golf" and cfg.throw.spin == (-3.0, 0.0, 1.5) and cfg.camera.fov == 70.0
        assert cfg.render.shadow is False and cfg.resim == "traj" and cfg.throw.start_depth == 1.25
    finally:
        session.close()


def test_a_kept_world_simulates_bit_for_bit_like_a_fresh_one(served):
    from bouncecomp.pipeline import throw_into

    session = served[0]
    scene = session.scene
    for body in ({"start": [160, 100], "aim": [250, 90], "speed": 2},
                 {"start": [40, 200], "aim": [300, 230], "speed": 4, "spin": [0, 20, 0]},
                 {"start": [160, 230], "start_depth": 5.9, "speed": 1}):  # starts inside the floor: moved out
        cfg, _ = session.config_of(body)
        kept = throw_into(scene, cfg, world=session._world)
        fresh = throw_into(scene, cfg)
        assert np.array_equal(kept.simulated.position, fresh.simulated.position)
        assert np.array_equal(kept.simulated.contacts, fresh.simulated.contacts)
        assert kept.launch.notes == fresh.launch.notes


# --- the API ---------------------------------------------------------------------------------------

def test_bound_to_loopback_and_token_required(served):
    session, server, base = served
    assert server.server_address[0] == "127.0.0.1"
    for method, path in (("GET", "/"), ("GET", "/scene"), ("GET", "/photo"), ("GET", "/place.js"),
                         ("POST", "/trajectory"), ("POST", "/render"), ("GET", "/render"), ("GET", "/nope")):
        for token in (None, "", "wrong", session.token[:-1]):
            status, data = request(base, method, path, {}, token=token)
            assert status == 403 and "token" in data["error"], (method, path, token)
    status, page = request(base, "GET", "/", token=session.token)
    assert status == 200 and session.token.encode() in page and b"__TOKEN__" not in page
    status, png = request(base, "GET", "/photo", token=session.token)
    assert status == 200 and Image.open(io.BytesIO(png)).size == (320, 240)
    # An address of this machine other than loopback does not answer.
    others = set()
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            others.add(info[4][0])
    except OSError:
        pass
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # no packet is sent: this only picks the outgoing interface
            others.add(s.getsockname()[0])
        except OSError:
            pass
    others = {a for a in others if not a.startswith("127.") and a != "0.0.0.0"}
    if not others:
        pytest.skip("this machine has no address but loopback")
    for addr in others:
        with pytest.raises(OSError):
            socket.create_connection((addr, server.server_address[1]), timeout=2).close()


def test_bad_values_get_the_cli_messages(served, room, tmp_path):
    session, _, base = served
    photo, depth = room
    for body, flags in (({"speed": 99}, ["--speed", "99"]), ({"spin": [0, 600, 0]}, ["--spin", "0,600,0"]),
                        ({"start": [10, float("nan")]}, ["--start", "10,nan"]),
                        ({"start": [400, 10]}, ["--start", "400,10"]),
                        ({"start_depth": -1}, ["--start-depth", "-1"]), ({"resim": "fast"}, ["--resim", "fast"])):
        status, data = request(base, "POST", "/trajectory", body, token=session.token)
        assert status == 400, (body, data)
        r = CliRunner().invoke(app, ["render", str(photo), "--depth", str(depth), "--out", str(tmp_path / "o"), *flags])
        assert r.exit_code == 2
        assert f"error: {data['error']}" in " ".join(r.output.split()), (r.output, data)
    # A ball that cannot start where it is put is a 400 too, with the shot's message.
    status, data = request(base, "POST", "/trajectory", {"start": [160, 100], "aim": [160, 100]}, token=session.token)
    assert status == 400 and "direction is zero" in data["error"]


def test_request_limits_and_methods(served):
    session, _, base = served
    t = session.token
    assert request(base, "POST", "/trajectory", raw=b"x" * (place_server.MAX_BODY + 1), token=t)[0] == 413
    assert request(base, "POST", "/trajectory", raw=b"{", token=t)[0] == 400
    assert request(base, "POST", "/trajectory", raw=b"[" * 5000 + b"]" * 5000, token=t)[0] == 400
    assert request(base, "POST", "/trajectory", raw="{\"speed\": 1}".encode("utf-16"), token=t)[0] == 400
    assert request(base, "PUT", "/trajectory", {}, token=t)[0] == 405
    assert request(base, "GET", "/trajectory", token=t)[0] == 405
    assert request(base, "GET", "/../../etc/passwd", token=t)[0] == 404
    status, data = request(base, "POST", "/trajectory", {}, token=t)
    assert status == 200 and data["path"] and data["command"].startswith("bouncecomp render ")


def test_fuzzed_bodies_never_break_the_server(served):
    session, _, base = served
    t = session.token
    rng = random.Random(0)
    values = [None, True, 0, -1, 1, 2.5, 1e308, -1e308, 10 ** 30, float("nan"), float("inf"), "", "x", "tennis",
              "off", "full", [], [1], [1, 2], [1, 2, 3], ["a", "b"], [None, 1], {}, {"a": 1}, [1e9, -1e9],
              [float("nan"), 1], [400, 10], [160, 100]]
    fields = list(place_server.THROW_FIELDS) + ["path", "photo", "out", "__proto__"]
    statuses = []
    for i in range(300):
        kind = rng.random()
        if kind < 0.7:
            body = {f: rng.choice(values) for f in rng.sample(fields, rng.randint(0, 4))}
            raw = json.dumps(body).encode()
        elif kind < 0.8:
            raw = bytes(rng.randrange(256) for _ in range(rng.randint(0, 64)))
        elif kind < 0.9:
            raw = json.dumps(rng.choice(values)).encode()
        elif kind < 0.95:
            raw = b'{"speed": ' + b"9" * rng.randint(1, 6000) + b"}"
        else:
            raw = b"{" * rng.randint(1, 3) + b"x" * rng.randint(0, 3 * place_server.MAX_BODY)
        try:
            status, data = request(base, "POST", "/trajectory", raw=raw, token=t)
        except (ConnectionResetError, BrokenPipeError):  # an oversize body refused before it was all sent
            assert len(raw) > place_server.MAX_BODY
            continue
        statuses.append(status)
        assert status in (200, 400, 413), (raw[:200], status, data)
        if status != 200:
            assert isinstance(data, dict) and data["error"]
    assert statuses.count(200) > 10 and statuses.count(400) > 100
    # /render refuses the same bad bodies (an unknown field: nothing starts).
    for v in values:
        assert request(base, "POST", "/render", {"speed": 1, "bogus": v}, token=t)[0] == 400
    assert request(base, "GET", "/render", token=t) == (200, {"state": "idle"})
    assert request(base, "GET", "/scene", token=t)[0] == 200


def test_one_render_at_a_time(room, tmp_path, monkeypatch):
    photo, depth = room
    release = threading.Event()
    written = []

    def slow_frames(shot, **kwargs):
        release.wait(10)
        shot.timings["render"] = 0.0
        yield from range(len(shot.frames))

    def write(shot, root, frames):
        written.append((shot, len(list(frames))))
        return Path(root) / "room"

    monkeypatch.setattr(place_server, "render_frames", slow_frames)
    monkeypatch.setattr(place_server, "write_shot", write)
    session = _session(photo, tmp_path / "out", depth=depth, **FAST)
    try:
        first = session.start_render({"start": [160, 100], "speed": 1})
        assert first["state"] == "running" and first["command"].startswith("bouncecomp render")
        with pytest.raises(place_server._Busy):
            session.start_render({"start": [150, 100], "speed": 1})
        release.set()
        deadline = time.monotonic() + 10
        while session.renders.status()["state"] == "running" and time.monotonic() < deadline:
            time.sleep(0.05)
        state = session.renders.status()
        assert state["state"] == "done" and [s["name"] for s in state["stages"]][-1] == "export"
        assert len(written) == 1 and written[0][0].config.throw.start_uv == (160.0, 100.0)
        assert state["frames"] == written[0][1] == len(written[0][0].frames) > 0
        assert session.start_render({"start": [150, 100], "speed": 1})["state"] == "running"  # free again
    finally:
        release.set()
        session.renders.wait()
        session.close()


# --- the command -----------------------------------------------------------------------------------

def test_cli_place_is_one_library_call(room, tmp_path, monkeypatch):
    photo, depth = room
    calls = []
    monkeypatch.setattr("bouncecomp.place.serve", lambda *a, **k: calls.append((a, k)))
    r = CliRunner().invoke(app, ["place", str(photo), "--depth", str(depth), "--speed", "2", "--port", "8123",
                                 "--no-browser", "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    (args, kwargs), = calls
    assert args[0] == photo and args[1]["speed"] == 2.0 and args[1]["depth"] == depth
    assert kwargs["port"] == 8123 and kwargs["open_browser"] is False and kwargs["out_dir"] == tmp_path / "o"
    assert args[2](args[1]) == build_config(args[1], photo)[0]


def test_cli_place_bad_photo_is_renders_error(tmp_path):
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"not a jpeg")
    for photo in (tmp_path / "nope.jpg", broken):
        a = CliRunner().invoke(app, ["render", str(photo), "--out", str(tmp_path / "o")])
        b = CliRunner().invoke(app, ["place", str(photo), "--no-browser", "--out", str(tmp_path / "o")])
        assert a.exit_code == b.exit_code == 2
        line = [x for x in a.output.splitlines() if x.startswith("error:")]
        assert line and line[0] in b.output.splitlines(), (a.output, b.output)


# --- the page in a real browser, the server a real `bouncecomp place` ------------------------------

def _start_place(photo, depth, out) -> tuple[subprocess.Popen, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "bouncecomp.cli", "place", str(photo), "--depth", str(depth),
                             "--no-browser", "--out", str(out), "--duration", "0.6", "--fps", "10",
                             "--resim", "off"],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
                            preexec_fn=default_sigint)
    lines = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"open (http://\S+)", line)
        if m:
            # Keep reading what it prints, so that a full pipe never blocks it.
            threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
            proc.lines = lines
            return proc, m.group(1)
    proc.kill()
    raise AssertionError("bouncecomp place did not print its URL:\n" + "".join(lines))


def _layer(page, name) -> np.ndarray:
    url = page.evaluate(f"document.getElementById('{name}').toDataURL('image/png')")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGBA"))


def _client_xy(page, u, v) -> tuple[float, float]:
    rect = page.evaluate("(() => { const r = document.getElementById('marks-layer').getBoundingClientRect();"
                         " return [r.left, r.top, r.width, r.height]; })()")
    return rect[0] + (u + 0.5) * rect[2] / 320, rect[1] + (v + 0.5) * rect[3] / 240


def _mouse(page, kind, x, y):
    page.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", buttons=0 if kind == "mouseReleased"
              else 1, clickCount=1)


def _segment_distance(points: np.ndarray, path: list) -> np.ndarray:
    best = np.full(len(points), np.inf)
    for a, b in zip(path[:-1], path[1:]):
        if a is None or b is None:
            continue
        a, b = np.asarray(a), np.asarray(b)
        ab = b - a
        t = np.clip(((points - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return best


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary on PATH (Debian: apt-get install -y chromium)")
def test_page_in_headless_chromium(room, tmp_path, gl):
    photo, depth = room
    proc, url = _start_place(photo, depth, tmp_path / "page-out")
    try:
        with Browser(CHROMIUM, url, tmp_path / "profile", timeout=30) as page:
            page.wait_for("window.place && place.scene && place.last && place.idle()", timeout=30)
            # Click a start, drag an aim.
            x0, y0 = _client_xy(page, 100, 90)
            x1, y1 = _client_xy(page, 220, 70)
            _mouse(page, "mousePressed", x0, y0)
            for k in range(1, 6):
                _mouse(page, "mouseMoved", x0 + (x1 - x0) * k / 5, y0 + (y1 - y0) * k / 5)
            _mouse(page, "mouseReleased", x1, y1)
            page.wait_for("place.idle() && place.last", timeout=20)
            body = page.evaluate("throwBody()")
            assert abs(body["start"][0] - 100) <= 1 and abs(body["start"][1] - 90) <= 1
            assert abs(body["aim"][0] - 220) <= 1 and abs(body["aim"][1] - 70) <= 1
            drawn = page.evaluate("place.last")
            token = url.split("token=")[1]
            base = url.split("/?")[0]
            status, reply = request(base, "POST", "/trajectory", body, token=token)
            assert status == 200
            assert {k: v for k, v in reply.items() if k != "ms"} == {k: v for k, v in drawn.items() if k != "ms"}

            # The path layer: a lit pixel under every sample, and nothing lit away from the path.
            path = _layer(page, "path-layer")
            assert path.shape == (240, 320, 4)
            samples = [p for p in reply["path"] if p and 0 <= p[0] <= 319 and 0 <= p[1] <= 239]
            assert len(samples) > 20
            assert all(path[int(round(v)), int(round(u)), 3] > 0 for u, v in samples)
            lit = np.argwhere(path[..., 3] > 0)[:, ::-1].astype(float)
            assert len(lit) and _segment_distance(lit, reply["path"]).max() < 2.5
            # The balls layer: exactly the pixels of the balls' masks.
            balls = _layer(page, "balls-layer")[..., 3] > 0
            expected = np.zeros((240, 320), bool)
            for b in reply["balls"]:
                if b["w"]:
                    bits = np.unpackbits(np.frombuffer(base64.b64decode(b["mask"]), np.uint8))[:b["w"] * b["h"]]
                    expected[b["y0"]:b["y0"] + b["h"], b["x0"]:b["x0"] + b["w"]] |= bits.reshape(b["h"], b["w"]) > 0
            assert expected.sum() > 0 and np.array_equal(balls, expected)

            # A value out of range: the CLI's message on the page, nothing drawn.
            page.evaluate("(() => { const e = document.getElementById('speed-num'); e.value = 99;"
                          " e.dispatchEvent(new Event('change')); })()")
            page.wait_for("place.idle() && place.error", timeout=20)
            assert page.evaluate("document.getElementById('error').textContent") == \
                "--speed (throw.speed) must be a number of m/s in [0, 50], got 99.0"
            assert (_layer(page, "path-layer")[..., 3] == 0).all()
            page.evaluate("(() => { const e = document.getElementById('speed-num'); e.value = 2.5;"
                          " e.dispatchEvent(new Event('change')); })()")
            page.wait_for("place.idle() && !place.error", timeout=20)

            # Render, then the same shot through the command the page gives.
            page.evaluate("document.getElementById('render').click()")
            state = page.wait_for("place.render && place.render.state !== 'running' && place.render", timeout=120)
            assert state["state"] == "done", state
            command = page.evaluate("document.getElementById('command').value")
            assert command == state["command"]
    finally:
        proc.send_signal(signal.SIGINT)  # Ctrl-C stops it cleanly
        try:
            rc = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert rc == 0 and "stopped" in "".join(proc.lines), "".join(proc.lines)

    words = shlex.split(command)
    assert words[:3] == ["bouncecomp", "render", str(photo)] and "--speed" in words
    words[words.index("--out") + 1] = str(tmp_path / "cli-out")
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    r = subprocess.run([sys.executable, "-m", "bouncecomp.cli", *words[1:], "--quiet"], env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    page_shot, cli_shot = tmp_path / "page-out" / "room", tmp_path / "cli-out" / "room"
    files = sorted(p.relative_to(page_shot) for p in page_shot.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(cli_shot) for p in cli_shot.rglob("*") if p.is_file())
    assert Path("shot.toml") in files and Path("room.mp4") in files and len(files) > 10
    # No file records a time or a duration: every one is compared.
    different = [str(f) for f in files if (page_shot / f).read_bytes() != (cli_shot / f).read_bytes()]
    assert not different, different
