"""The command line: thin over the library, one library call per command.

Exit codes: 0 done, 1 shot failed, 2 bad input or usage.
"""
from __future__ import annotations

import contextlib
import functools
import inspect
import json
import logging
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Optional

import typer
from typer.core import TyperGroup
from rich.console import Console
from rich.logging import RichHandler
from rich.markup import escape
from rich.table import Table

from . import __version__
from .errors import EXIT_SHOT_FAILED, BouncecompError, InputError, ShotError

err = Console(stderr=True, highlight=False, soft_wrap=True)  # one error, one line
out = Console(highlight=False)

EXAMPLES = """
Examples:

\b
  bouncecomp photo.jpg --ball tennis
  bouncecomp photo.jpg --ball basketball --start 640,200 --start-depth 2 --speed 3 --aim 900,300
  bouncecomp photo.jpg --depth photo_depth.png --duration 3 --fps 24
  bouncecomp render --config out/photo/shot.toml
  bouncecomp presets
  bouncecomp doctor
"""

class _PhotoFirstGroup(TyperGroup):
    """``bouncecomp PHOTO ...`` means ``bouncecomp render PHOTO ...``."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help"):
            args = ["render", *args]
        return super().parse_args(ctx, args)


app = typer.Typer(cls=_PhotoFirstGroup, add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Throw a virtual ball into a still photo and get editor-ready frames and video.\n" + EXAMPLES,
                  context_settings={"help_option_names": ["-h", "--help"]})


def _floats(value: Optional[str], n: int, flag: str) -> Optional[tuple]:
    if value is None:
        return None
    parts = value.replace(" ", "").split(",")
    try:
        nums = tuple(float(p) for p in parts)
    except ValueError:
        nums = ()
    if len(nums) != n:
        raise typer.BadParameter(f"expected {n} comma-separated numbers, got {value!r}", param_hint=flag)
    return nums


def _setup_logging(quiet: bool) -> None:
    if err.is_terminal:
        handler: logging.Handler = RichHandler(console=err, show_time=False, show_path=False, markup=False)
        fmt = "%(message)s"
    else:  # a log file or a pipe: one record, one line (rich would wrap it at 80 columns)
        handler, fmt = logging.StreamHandler(sys.stderr), "%(levelname)-8s %(message)s"
    logging.basicConfig(level=logging.WARNING if quiet else logging.INFO, handlers=[handler], format=fmt, force=True)


def _fail(exc: Exception) -> None:
    if isinstance(exc, BouncecompError):
        err.print(f"[bold red]error:[/] {escape(str(exc))}")
        raise typer.Exit(exc.exit_code)
    if os.environ.get("BOUNCECOMP_TRACEBACK"):
        raise exc
    err.print(f"[bold red]shot failed:[/] {type(exc).__name__}: {exc} "
              "(set BOUNCECOMP_TRACEBACK=1 to see where)")
    raise typer.Exit(EXIT_SHOT_FAILED)


@contextlib.contextmanager
def _boundary(interrupted: str = ""):
    """The edge of a command: a failure becomes one line and its exit code (no traceback for a
    user's mistake), Ctrl-C exits 130 saying what was kept."""
    try:
        yield
    except (typer.BadParameter, typer.Exit):
        raise
    except KeyboardInterrupt:
        err.print("[bold red]interrupted[/]" + (f": {interrupted}" if interrupted else ""))
        raise typer.Exit(130) from None
    except Exception as exc:  # noqa: BLE001 - the boundary
        _fail(exc)


@contextlib.contextmanager
def _naming(photo):
    """A scene or throw that cannot be made of ``photo`` (the ball cannot start, nothing to bounce on) says which
    photo; a failure writing the shot names its own file."""
    try:
        yield
    except ShotError as exc:
        if exc.path is not None:
            raise
        raise ShotError(str(exc), path=photo) from None


def _shot_options(
    *,
    config: Annotated[Optional[Path], typer.Option(help="A shot.toml to start from (flags override it).")] = None,
    ball: Annotated[Optional[str], typer.Option(help="Ball preset name or a .toml file (see `bouncecomp presets`).")] = None,
    surface: Annotated[Optional[str], typer.Option(help="Surface preset (wood, carpet, tile, concrete) or a .toml file.")] = None,
    depth_backend: Annotated[Optional[str], typer.Option(help="auto, prior, file, hf, learned or embedded (the photo's own depth map; auto uses it when the file has one).")] = None,
    depth: Annotated[Optional[Path], typer.Option(help="Depth file for the file backend (.npy/.npz metres, 16-bit PNG, .exr, .pfm).")] = None,
    depth_scale: Annotated[Optional[float], typer.Option(help="Metres per unit of a PNG depth file [default: 0.001].")] = None,
    depth_model: Annotated[Optional[str], typer.Option(help="Local folder or hub id of a transformers depth model (hf backend).")] = None,
    fov: Annotated[Optional[float], typer.Option(help="Horizontal field of view in degrees when the photo has no EXIF focal length [default: 60].")] = None,
    focal_px: Annotated[Optional[float], typer.Option(help="Focal length in pixels; overrides EXIF and --fov.")] = None,
    pitch: Annotated[Optional[float], typer.Option(help="Degrees the camera looks down; wins over the photo's lines [default: from the lines, else 0].")] = None,
    roll: Annotated[Optional[float], typer.Option(help="Degrees the camera is turned about its axis, + when the horizon rises to the right [default: from the lines, else 0].")] = None,
    calibrate: Annotated[Optional[bool], typer.Option("--calibrate/--no-calibrate", help="Read pitch, roll and (without EXIF) focal length from the photo's lines, and where they give none, gravity from the depth network's up head [default: on].")] = None,
    camera_height: Annotated[Optional[float], typer.Option(help="Camera height above the floor in metres: the prior's room, and the scale of estimated depth [default: 1.5 for the prior].")] = None,
    scale: Annotated[Optional[str], typer.Option(help="Metric scale of estimated depth: network, camera-height or blend (their geometric mean) [default: blend; camera-height when --camera-height is given].")] = None,
    start: Annotated[Optional[str], typer.Option(help="Start pixel U,V [default: centre column, 40% down].")] = None,
    start_depth: Annotated[Optional[float], typer.Option(help="Start depth in metres [default: nearest depth whose landing spot is in view].")] = None,
    start_point: Annotated[Optional[str], typer.Option(help="Start as a camera-space point X,Y,Z in metres.")] = None,
    speed: Annotated[Optional[float], typer.Option(help="Launch speed in m/s [default: 0.6, the paper's].")] = None,
    aim: Annotated[Optional[str], typer.Option(help="Throw towards pixel U,V [default: away from the camera centre].")] = None,
    direction: Annotated[Optional[str], typer.Option(help="Launch direction X,Y,Z in camera space.")] = None,
    spin: Annotated[Optional[str], typer.Option(help="Angular velocity X,Y,Z in rad/s, camera space.")] = None,
    duration: Annotated[Optional[float], typer.Option(help="Seconds of motion [default: 1.5].")] = None,
    substep_hz: Annotated[Optional[float], typer.Option(help="Physics sub-steps per second [default: 240].")] = None,
    fps: Annotated[Optional[float], typer.Option(help="Output frames per second (24, 25, 30, 60...) [default: 30].")] = None,
    start_frame: Annotated[Optional[int], typer.Option(help="Number of the first frame in file names (1001 is common in VFX) [default: 1].")] = None,
    max_triangles: Annotated[Optional[int], typer.Option(help="Triangle budget of the scene mesh [default: 40000].")] = None,
    resim: Annotated[Optional[str], typer.Option(help="Neural re-simulation: full (the paper's method: H corrects the depth range, simulate again, G corrects the trajectory), traj (G only), depth (H only) or off (plain simulation on the estimated depth) [default: full].")] = None,
    seed: Annotated[Optional[int], typer.Option(help="Seed for everything random [default: 0].")] = None,
    variants: Annotated[int, typer.Option(help="Render N plausible variants (different z of the trajectory network), named <stem>_v1...")] = 1,
    gl: Annotated[Optional[str], typer.Option("--gl", help="Offscreen GL platform: auto, egl or osmesa.")] = None,
    samples: Annotated[Optional[int], typer.Option(help="Supersampling per axis for antialiased edges [default: 2].")] = None,
    shadow: Annotated[Optional[bool], typer.Option("--shadow/--no-shadow", help="Cast the ball's shadow on the scene [default: on].")] = None,
    shadow_softness: Annotated[Optional[float], typer.Option(help="0 = hard shadow edge, 1 = very soft [default: 0.5].")] = None,
    light: Annotated[Optional[str], typer.Option(help="Key light AZ,EL in degrees [default: estimated from the photo].")] = None,
    motion_blur: Annotated[Optional[int], typer.Option(help="Sub-frame samples across the shutter; 1 = off [default: 1].")] = None,
    shutter: Annotated[Optional[float], typer.Option(help="Shutter angle in degrees [default: 180].")] = None,
    bit_depth: Annotated[Optional[int], typer.Option(help="Bits per channel of the ball/ PNG pass: 8 or 16 [default: 8].")] = None,
    exr: Annotated[Optional[bool], typer.Option("--exr/--no-exr", help="Also write multi-layer OpenEXR frames (ball RGBA, shadow, depth).")] = None,
    prores: Annotated[Optional[bool], typer.Option("--prores/--no-prores", help="Also write ProRes 4444 .mov files of the ball (with alpha) and the shadow.")] = None,
    gif: Annotated[Optional[bool], typer.Option("--gif/--no-gif", help="Write a small preview GIF [default: on].")] = None,
    strobe: Annotated[Optional[bool], typer.Option("--strobe/--no-strobe", help="Write the strobe still [default: on].")] = None,
    strobe_every: Annotated[Optional[int], typer.Option(help="Frames between strobe copies; 0 = about 12 copies [default: 0].")] = None,
    usd: Annotated[Optional[bool], typer.Option("--usd/--no-usd", help="Also write <stem>.usd: the camera, the scene as a holdout, the animated ball (needs usd-core).")] = None,
    track: Annotated[Optional[bool], typer.Option("--track/--no-track", help="Also write the ball's 2D track: <stem>_track.csv and an After Effects script <stem>_track.jsx.")] = None,
    nuke: Annotated[Optional[bool], typer.Option("--nuke/--no-nuke", help="Also write Nuke .chan files of the camera and the ball.")] = None,
    video: Annotated[Optional[bool], typer.Option("--video/--no-video", help="Write <stem>.mp4.")] = None,
    frames: Annotated[Optional[bool], typer.Option("--frames/--no-frames", help="Write the PNG sequences.")] = None,
    debug: Annotated[bool, typer.Option(help="Also write scene.ply and a coloured depth preview.")] = False,
    preview: Annotated[Optional[bool], typer.Option("--preview/--no-preview", help="Only the strobe still and trajectory.json (and shot.toml), rendering only the frames the strobe shows: for placing a throw; --no-preview turns a preview's shot.toml back into the full shot [default: off].")] = None,
    cache: Annotated[Optional[bool], typer.Option("--cache/--no-cache", help="Read and keep the photo's scene (camera, depth, geometry) in the scene cache, so the next throw into it skips those stages; the shot is the same either way. Folder: $BOUNCECOMP_CACHE, else $XDG_CACHE_HOME/bouncecomp, else ~/.cache/bouncecomp [default: on].")] = None,
) -> None:
    """Every option of a shot, defined once: ``render`` and ``batch`` both take them."""


_SHOT_PARAMS = list(inspect.signature(_shot_options, eval_str=True).parameters.values())


def shot_options(command):
    """Decorator: append the shot options to ``command``'s signature and hand them over as ``shot=dict``."""
    own = [p for p in inspect.signature(command, eval_str=True).parameters.values() if p.name != "shot"]
    names = [p.name for p in _SHOT_PARAMS]

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        opts = {n: kwargs.pop(n) for n in names}
        return command(*args, shot=opts, **kwargs)

    wrapper.__signature__ = inspect.Signature(own + _SHOT_PARAMS)
    wrapper.__annotations__ = {p.name: p.annotation for p in own + _SHOT_PARAMS}
    del wrapper.__wrapped__  # typer must see the new signature, not the original
    return wrapper


def variant_configs(cfg, n: int) -> list:
    """``--variants N``: the same shot with N seeds (seed, seed + 1, ...), so N different z."""
    if n < 1:
        raise InputError(f"--variants must be >= 1, got {n}")
    if n > 1 and cfg.resim not in ("full", "traj"):
        raise InputError("--variants needs --resim full or traj: without the trajectory network every variant "
                         "is the same simulation")
    return [replace(cfg, seed=cfg.seed + k) for k in range(n)]


def build_config(opts: dict, photo: Optional[Path]):
    """The shot options -> (ShotConfig, photo path): flag > shot file > preset > default."""
    from .config import ShotConfig, load_ball, load_shot, load_surface, update

    cfg = load_shot(opts["config"]) if opts["config"] is not None else ShotConfig()
    if photo is None:
        if not cfg.photo:
            raise InputError("give a PHOTO (or --config with a shot.toml)")
        photo = Path(cfg.photo)
    o = opts
    cfg = replace(
        cfg,
        ball=load_ball(o["ball"]) if o["ball"] else cfg.ball,
        surface=load_surface(o["surface"]) if o["surface"] else cfg.surface,
        camera=update(cfg.camera, fov=o["fov"], focal_px=o["focal_px"], pitch=o["pitch"], roll=o["roll"],
                      calibrate=o["calibrate"], camera_height=o["camera_height"]),
        depth=update(cfg.depth, backend=o["depth_backend"], path=None if o["depth"] is None else str(o["depth"]),
                     scale=o["depth_scale"], model=o["depth_model"]),
        geometry=update(cfg.geometry, max_triangles=o["max_triangles"],
                        scale=o["scale"] or ("camera-height" if o["camera_height"] is not None else None)),
        throw=update(cfg.throw, start_uv=_floats(o["start"], 2, "--start"), start_depth=o["start_depth"],
                     start_point=_floats(o["start_point"], 3, "--start-point"), speed=o["speed"],
                     aim_uv=_floats(o["aim"], 2, "--aim"), direction=_floats(o["direction"], 3, "--direction"),
                     spin=_floats(o["spin"], 3, "--spin")),
        physics=update(cfg.physics, duration=o["duration"], substep_hz=o["substep_hz"]),
        render=update(cfg.render, platform=o["gl"], samples=o["samples"], shadow=o["shadow"],
                      shadow_softness=o["shadow_softness"], light=_floats(o["light"], 2, "--light"),
                      motion_blur=o["motion_blur"], shutter=o["shutter"]),
        export=update(cfg.export, fps=o["fps"], start_frame=o["start_frame"], video=o["video"],
                      frames=o["frames"], debug=o["debug"] or None, bit_depth=o["bit_depth"], exr=o["exr"],
                      prores=o["prores"], gif=o["gif"], strobe=o["strobe"], strobe_every=o["strobe_every"],
                      usd=o["usd"], track=o["track"], nuke=o["nuke"], preview=o["preview"]),
    )
    cfg = update(cfg, resim=o["resim"], seed=o["seed"])
    if o["depth"] is not None and o["depth_backend"] is None:
        cfg = replace(cfg, depth=replace(cfg.depth, backend="file"))
    cfg.validate()
    _check_preview(o, cfg)
    return cfg, photo


PREVIEW_CONFLICTS = ("video", "frames", "gif", "exr", "prores", "usd", "track", "nuke", "debug")
"""Outputs a preview does not write: asking for one on the same command line as --preview is refused."""


def _check_preview(opts: dict, cfg) -> None:
    """A preview writes the strobe and trajectory.json only. A flag on the same command asking for more
    is a contradiction, said in one line; the same setting from a shot.toml is kept for the full shot."""
    if not cfg.export.preview:
        return
    asked = [f"--{name}" for name in PREVIEW_CONFLICTS if opts.get(name)]
    if asked:
        raise InputError(f"--preview writes only the strobe still and trajectory.json, not {', '.join(asked)}: "
                         "drop one or the other")


@app.command("render", help="Render one photo (also the default: `bouncecomp PHOTO`).\n" + EXAMPLES)
@shot_options
def render_cmd(
    photo: Annotated[Optional[Path], typer.Argument(help="The photo (JPEG, PNG, WebP, TIFF, BMP).",
                                                    show_default=False)] = None,
    *,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Output root; the shot goes to OUT/<stem>/.")] = Path("out"),
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Only warnings and errors.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print a machine-readable summary on stdout.")] = False,
    shot: dict,
) -> None:
    _setup_logging(quiet or as_json)
    with _boundary("nothing was written"):
        from .export import check_exports, check_output_root, write_shot
        from .pipeline import compose, is_warning, render_frames
        from .cache import cached_arrays
        from .image import photo_pixels
        from .render.process import start as start_renderer

        cfg, photo = build_config(shot, photo)
        check_output_root(out_dir)
        check_exports(cfg.export)

        def on_stage(name: str, seconds: float) -> None:
            if not (quiet or as_json):
                err.print(f"  [green]✓[/] {name:<9} {seconds * 1000:8.0f} ms")

        if not (quiet or as_json):
            err.print(f"[bold]bouncecomp[/] {photo}")
        # The renderer gets ready (imports, GL, textures) in a process of its own while the scene is built, and
        # is kept for this process's next shot; not for --preview, whose scene is built sooner than a render
        # process is ready (measured no faster).
        store = cached_arrays if shot["cache"] is not False else None  # where the ball's maps are kept
        renderer = (start_renderer(cfg.ball, cfg.render.platform, pixels=photo_pixels(photo), store=store)
                    if not cfg.export.preview else None)
        if renderer is None:  # this process renders: its ball's maps are drawn beside the scene
            from .render.textures import draw_soon

            draw_soon(cfg.ball, store=store)
        folders = []
        log = logging.getLogger("bouncecomp")
        for k, vcfg in enumerate(variant_configs(cfg, shot["variants"]), start=1):
            with _naming(photo):
                result = compose(photo, vcfg, on_stage=on_stage, render=False, cache=shot["cache"] is not False)
            for note in result.notes:
                (log.warning if is_warning(note) else log.info)(note)
            name = f"{result.stem}_v{k}" if shot["variants"] > 1 else None
            # Each frame is written while the next one renders.
            folders.append(write_shot(result, out_dir, name=name,
                                      frames=render_frames(result, on_stage=on_stage, renderer=renderer)))
        folder = folders[0]
    summary = {
        "photo": str(photo), "output": str(folder), "outputs": [str(f) for f in folders], "frames": len(result.frames), "fps": cfg.export.fps,
        "depth_backend": result.depth_backend, "depth_source": result.depth.source,
        "intrinsics": result.intrinsics.to_dict(), "camera": result.camera.to_dict(), "gravity_source": result.geometry.gravity_source,
        "bounces": [round(float(result.trajectory.t[i]), 4) for i in result.trajectory.bounces()],
        "timings_s": {k: round(v, 4) for k, v in result.timings.items()}, "notes": result.notes,
        "scene_cache": result.scene_cache,
    }
    if as_json:
        out.print_json(json.dumps(summary))
    elif not quiet:
        err.print(f"[bold green]done[/] {len(result.frames)} frames -> {folder}/")


@app.command("place", help="Place the throw by pointing at the photo: a local page (127.0.0.1 only) that draws "
                           "the trajectory as you click a start and drag an aim, renders the shot as `render` "
                           "would and gives its command line. Ctrl-C stops it.")
@shot_options
def place_cmd(
    photo: Annotated[Path, typer.Argument(help="The photo (JPEG, PNG, WebP, TIFF, BMP).", show_default=False)],
    *,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Output root of the page's renders; each shot goes to OUT/<stem>/.")] = Path("out"),
    port: Annotated[Optional[int], typer.Option(help="Port on 127.0.0.1 [default: a free one].")] = None,
    browser: Annotated[bool, typer.Option("--browser/--no-browser", help="Open the page in the default browser.")] = True,
    shot: dict,
) -> None:
    _setup_logging(False)
    with _boundary():
        from .place import serve

        serve(photo, shot, lambda options: build_config(options, photo)[0], out_dir=out_dir, port=port,
              open_browser=browser, say=err.print)


@app.command("presets", help="List the ball and surface presets.")
def presets_cmd() -> None:
    from .config import load_ball, load_surface, preset_names

    t = Table(title="balls (--ball)")
    for col in ("name", "diameter mm", "mass g", "restitution", "drag Cd", "description"):
        t.add_column(col)
    for n in preset_names("balls"):
        b = load_ball(n)
        t.add_row(n, f"{2000 * b.radius:.1f}", f"{1000 * b.mass:.1f}", f"{b.restitution:.2f}",
                  f"{b.drag_coefficient:.2f}", b.description)
    out.print(t)
    s = Table(title="surfaces (--surface)")
    for col in ("name", "restitution factor", "friction", "rolling", "description"):
        s.add_column(col)
    for n in preset_names("surfaces"):
        x = load_surface(n)
        s.add_row(n, f"{x.restitution:.2f}", f"{x.lateral_friction:.2f}", f"{x.rolling_friction:.3f}", x.description)
    out.print(s)


@app.command("doctor", help="Check which offscreen renderer works here and how to fix a machine where none does.")
def doctor_cmd() -> None:
    from .render.context import diagnose

    t = Table(title="offscreen rendering")
    for col in ("platform", "works", "detail"):
        t.add_column(col)
    reports = diagnose()
    for r in reports:
        t.add_row(r["platform"], "yes" if r["works"] else "no", r.get("error") or r.get("hint") or "")
    out.print(t)
    if not any(r["works"] for r in reports):
        err.print("[bold red]no offscreen renderer works.[/] " + "; ".join(r["hint"] for r in reports if r.get("hint")))
        raise typer.Exit(EXIT_SHOT_FAILED)


train_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None,
                        help="Train the project's networks on a ProcRooms data set (see `bouncecomp dataset`).")
app.add_typer(train_app, name="train")


@train_app.command("depth", help="Train the depth network and write models/depth_net.safetensors with its card.")
def train_depth_cmd(
    *,
    data: Annotated[list[Path], typer.Option(help="A ProcRooms folder (bouncecomp dataset generate); repeat to train on several.")],
    epochs: Annotated[int, typer.Option(help="Passes over the training split.")] = 30,
    batch_size: Annotated[int, typer.Option(help="Images per step.")] = 32,
    lr: Annotated[float, typer.Option(help="Peak learning rate (cosine schedule).")] = 2e-3,
    device: Annotated[str, typer.Option(help="auto (CUDA when present), cpu or cuda.")] = "auto",
    work: Annotated[Path, typer.Option(help="Checkpoint, CSV log and plots; re-running resumes from here.")] = Path("runs/depth"),
    models: Annotated[Path, typer.Option("--out", help="Where the weights and card go.")] = Path("models"),
    nyu: Annotated[Optional[Path], typer.Option(help="Real NYU RGB-D samples to measure on (rgb_*.jpg, depth_*.png).")] = None,
    init: Annotated[Optional[Path], typer.Option(help="Start from these weights (fine-tuning) instead of at random.")] = None,
    freeze_encoder: Annotated[bool, typer.Option("--freeze-encoder", help="With --init: train the decoder only, so the image encoding the re-simulation networks use stays the same.")] = False,
) -> None:
    _setup_logging(False)
    with _boundary("the last finished epoch is in the checkpoint; re-run to resume"):
        from .training.depth import TrainSettings, train_from_dataset

        settings = TrainSettings(epochs=epochs, batch_size=batch_size, lr=lr, device=device,
                                 freeze_encoder=freeze_encoder)
        command = " ".join(["bouncecomp", "train", "depth", *[a for d in data for a in ("--data", str(d))],
                            "--epochs", str(epochs), "--batch-size", str(batch_size), "--lr", str(lr),
                            "--device", device] + (["--nyu", str(nyu)] if nyu else [])
                           + (["--init", str(init)] if init else [])
                           + (["--freeze-encoder"] if freeze_encoder else []))
        result = train_from_dataset(data, work_dir=work, out=models, settings=settings, nyu_dir=nyu, init=init,
                                    command=command,
                                    on_epoch=lambda r: err.print(
                                        f"epoch {r['epoch']:4d}  train {r['train_loss']:.4f}  val {r['val_loss']:.4f}"
                                        f"  AbsRel {r['val_absrel']:.3f}  {r['seconds']:.0f} s"))
    err.print(f"[bold green]done[/] {result['path']}")
    out.print_json(json.dumps(result["card"]["metrics"]))


AnnotatedData = Annotated[list[Path], typer.Option(
    help="A ProcRooms folder annotated with `bouncecomp dataset annotate DIR --depth-backend learned`; repeat for "
         "several.")]
"""The --data of the trainings that read an annotation (G, H and the baselines; the up head)."""


@train_app.command("resim", help="Train the re-simulation networks G and H (and --baselines) on annotated ProcRooms "
                                   "data; write models/resim_*.safetensors and models/resim.json.")
def train_resim_cmd(
    *,
    data: AnnotatedData,
    epochs: Annotated[int, typer.Option(help="Passes over the training split (the paper: 1000).")] = 1000,
    batch_size: Annotated[int, typer.Option(help="Samples per step.")] = 256,
    lr: Annotated[float, typer.Option(help="Adam learning rate.")] = 2e-4,
    baselines: Annotated[bool, typer.Option("--baselines", help="Also train the 2D and 3D regression baselines.")] = False,
    keep: Annotated[str, typer.Option(help="best (the epoch with the lowest validation L2 of G) or last.")] = "best",
    scene: Annotated[str, typer.Option(help="Which annotation to learn from: raw (X0 on the estimated depth as it is) or product (X0 in the scene a shot builds; `dataset annotate --scene product`).")] = "raw",
    energy_weight: Annotated[Optional[float], typer.Option(help="Weight of a penalty on every rise of the ball's energy in G's output (not in the paper; 0 = the paper's loss). Default: the shipped networks' weight.")] = None,
    hidden: Annotated[Optional[int], typer.Option(help="Width of every MLP layer of G, H, D and the baselines. Default: the shipped networks' width.")] = None,
    layers: Annotated[Optional[int], typer.Option(help="Layers per MLP. Default: the shipped networks' count.")] = None,
    g_sees_start: Annotated[Optional[bool], typer.Option("--g-sees-start/--g-shape-only", help="Whether G reads where the throw starts beside the trajectory's shape (the paper's G reads the shape only). Default: as the shipped networks.")] = None,
    reads_image: Annotated[bool, typer.Option("--image/--no-image", help="Whether G and H read the image's encoding (the paper's; --no-image trains them on zeros in its place, an ablation).")] = True,
    seed: Annotated[int, typer.Option(help="Seed of the networks' initial weights, the batches and G's noise.")] = 0,
    device: Annotated[str, typer.Option(help="auto (CUDA when present), cpu or cuda.")] = "auto",
    work: Annotated[Path, typer.Option(help="Checkpoint, CSV log and plots; re-running resumes from here.")] = Path("runs/resim"),
    models: Annotated[Path, typer.Option("--out", help="Where the weights and card go.")] = Path("models"),
    ensemble_into: Annotated[Optional[Path], typer.Option(help="Then add this run's G and H to the networks in this folder as a member of their ensemble (the same command there but for --seed); a shot averages the members.")] = None,
) -> None:
    _setup_logging(False)
    with _boundary("the checkpoint (every 10 epochs) is kept; re-run to resume"):
        from .resim.clip import ResimConfig
        from .training.resim import ResimTrainSettings, train_from_dataset

        if keep not in ("best", "last"):
            raise InputError(f"--keep must be best or last, got {keep!r}")
        from .synth.dataset import annotation_name

        annotation_name("learned", scene)  # an unknown --scene is one line here, before any data is read
        if energy_weight is None:
            energy_weight = ResimTrainSettings.energy_weight
        if not energy_weight >= 0:
            raise InputError(f"--energy-weight must be 0 or more, got {energy_weight}")
        hidden = ResimConfig.hidden if hidden is None else hidden
        layers = ResimConfig.layers if layers is None else layers
        if hidden < 1 or layers < 1:
            raise InputError(f"--hidden and --layers must be at least 1, got {hidden} and {layers}")
        if g_sees_start is None:
            g_sees_start = ResimConfig.g_sees_start
        net = ResimConfig(hidden=hidden, layers=layers, g_sees_start=g_sees_start, reads_image=reads_image)
        settings = ResimTrainSettings(epochs=epochs, batch_size=batch_size, lr=lr, device=device, baselines=baselines,
                                      keep=keep, energy_weight=energy_weight, net=net, seed=seed)
        command = " ".join(["bouncecomp", "train", "resim", *[a for d in data for a in ("--data", str(d))],
                            "--epochs", str(epochs), "--batch-size", str(batch_size), "--lr", str(lr),
                            "--device", device] + (["--baselines"] if baselines else [])
                           + (["--keep", keep] if keep != "best" else [])
                           + ["--energy-weight", f"{energy_weight:g}"]
                           + (["--scene", scene] if scene != "raw" else [])
                           + (["--hidden", str(hidden)] if hidden != ResimConfig.hidden else [])
                           + (["--layers", str(layers)] if layers != ResimConfig.layers else [])
                           + (["--g-sees-start" if g_sees_start else "--g-shape-only"]
                              if g_sees_start != ResimConfig.g_sees_start else [])
                           + ([] if reads_image else ["--no-image"])
                           + (["--seed", str(seed)] if seed else []))

        def report(r: dict) -> None:
            if r["epoch"] % 10 == 0 or r["epoch"] == epochs:
                err.print(f"epoch {r['epoch']:5d}  G L2 {r['g_l2']:.4f}  val G L2 {r['val_g_l2']:.4f}"
                          f" (uncorrected {r['val_x0_l2']:.4f})  H {r['h_loss']:.4f}  {r['seconds']:.2f} s")

        if ensemble_into is not None:  # refused now, not after the training
            from .training.resim import add_ensemble_member, check_ensemble_member

            if ensemble_into.resolve() == models.resolve():
                raise InputError("--out must be another folder than --ensemble-into (the run would overwrite the "
                                 "ensemble's own networks)", path=ensemble_into)
            check_ensemble_member(ensemble_into, net, seed)
        result = train_from_dataset(data, work_dir=work, out=models, settings=settings, command=command,
                                    on_epoch=report, scene=scene)
        if ensemble_into is not None:
            members = add_ensemble_member(ensemble_into, models)["ensemble"]["members"]
            err.print(f"added to the ensemble in {ensemble_into}: {len(members) + 1} runs")
    err.print("[bold green]done[/] " + ", ".join(result["paths"]))
    out.print_json(json.dumps(result["card"]["validation"]))


@train_app.command("up", help="Train the up head (the camera's down from the depth network's image encoding, for "
                              "photos whose lines give none); write models/up_head.safetensors and its card.")
def train_up_cmd(
    *,
    data: AnnotatedData,
    epochs: Annotated[int, typer.Option(help="Passes over the training split.")] = 60,
    seed: Annotated[int, typer.Option(help="Seed of the first member's initial weights and batches (the others take the next ones).")] = 0,
    members: Annotated[int, typer.Option(help="Members trained from successive seeds, whose outputs a shot averages.")] = 5,
    scene: Annotated[str, typer.Option(help="Which annotation's encodings: raw or product (the encodings are the same; the data's annotation must exist).")] = "product",
    models: Annotated[Path, typer.Option("--out", help="Where the weights and card go.")] = Path("models"),
) -> None:
    _setup_logging(False)
    with _boundary():
        from .synth.dataset import annotation_name
        from .training.up import train_up

        annotation_name("learned", scene)
        command = " ".join(["bouncecomp", "train", "up", *[a for d in data for a in ("--data", str(d))],
                            "--epochs", str(epochs), "--seed", str(seed), "--members", str(members), "--scene", scene])
        result = train_up(data, models, epochs=epochs, seed=seed, members=members, scene=scene, command=command)
    err.print(f"[bold green]done[/] {result['path']}")
    out.print_json(json.dumps(result["card"]["metrics"]))


@app.command("eval", help="The paper's Table 1 on a ProcRooms split (every baseline, ablation and ours, with 95% "
                          "bootstrap intervals) and plausibility rates; writes OUT/table1.json, table1.md and plots.")
def eval_cmd(
    *,
    data: Annotated[Path, typer.Option(help="A ProcRooms folder annotated with the learned backend.")],
    split: Annotated[str, typer.Option(help="train, val or test.")] = "test",
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Where the results go.")] = Path("results"),
    limit: Annotated[Optional[int], typer.Option(help="Only the first N usable samples (a quick look).")] = None,
    n_boot: Annotated[int, typer.Option(help="Bootstrap resamples per interval.")] = 1000,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Processes scoring samples (the numbers do not depend on it).")] = 1,
    nyu: Annotated[Optional[Path], typer.Option(help="Also the real-depth comparison on these NYU RGB-D samples (rgb_*.jpg, depth_*.png).")] = None,
    scene: Annotated[str, typer.Option(help="Which annotation to score on: raw (X0 on the estimated depth as it is) or product (the scene a shot builds, held upright to the lines; the networks then run as in a shot).")] = "raw",
) -> None:
    _setup_logging(False)
    with _boundary("no results were written"):
        from rich.progress import Progress

        from .evaluate import table1

        settings = table1.EvalSettings(split=split, limit=limit, n_boot=n_boot, workers=workers, scene=scene)
        with Progress(console=err, transient=True) as bar:
            task = bar.add_task(f"eval {split}", total=None)
            result = table1.evaluate(data, out_dir, settings,
                                     progress=lambda k, n: bar.update(task, completed=k, total=n))
        if nyu is not None:
            from .evaluate import real_depth

            result["nyu"] = real_depth.evaluate_nyu(nyu, out_dir)
    from .evaluate import real_depth, table1

    out.print(table1.markdown(result))
    if "nyu" in result:
        out.print(real_depth.markdown(result["nyu"]))
    err.print(f"[bold green]done[/] {out_dir}/table1.json ({result['n']} samples, {result['seconds']:.0f} s)")


study_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None,
                        help="A blind side-by-side study for people: which clip looks more realistic?")
app.add_typer(study_app, name="study")
STUDY_METHODS = {"full": "Ours", "off": "Depth + fwdS.", "depth": "DepNet", "traj": "TrajNet"}


@study_app.command("make", help="Render each photo with two --resim modes and build OUT/index.html, a self-contained "
                                "voting page (votes download as CSV), with the secret OUT/key.json.")
@shot_options
def study_make_cmd(
    photos: Annotated[list[Path], typer.Argument(metavar="PHOTO", help="The photos.", show_default=False)],
    *,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="The study folder.")] = Path("study"),
    methods: Annotated[str, typer.Option(help="Two --resim modes to compare, comma-separated.")] = "full,off",
    shot: dict,
) -> None:
    _setup_logging(False)
    with _boundary():
        from dataclasses import replace

        from .evaluate.study import make_study
        from .export import write_shot
        from .pipeline import compose

        modes = [m.strip() for m in methods.split(",")]
        if len(modes) != 2 or len(set(modes)) != 2 or not set(modes) <= set(STUDY_METHODS):
            raise InputError(f"--methods must be two of {', '.join(STUDY_METHODS)}, got {methods!r}")
        clips = []
        for photo in photos:
            cfg, photo = build_config(shot, photo)
            if cfg.export.preview:
                raise InputError("a study is made of the shots' videos: it cannot use --preview")
            pair = []
            for mode in modes:
                result = compose(photo, replace(cfg, resim=mode), cache=shot["cache"] is not False)
                folder = write_shot(result, out_dir / "renders" / mode)
                pair.append(folder / f"{result.stem}.mp4")
                err.print(f"  [green]✓[/] {photo.name} {STUDY_METHODS[mode]}")
            clips.append((photo.name, *pair))
        page = make_study(clips, out_dir, methods=tuple(STUDY_METHODS[m] for m in modes), seed=shot["seed"] or 0)
    err.print(f"[bold green]done[/] open {page} in a browser; send voters the folder without key.json")


@study_app.command("score", help="Preference rates and exact binomial p-values from a votes CSV and the study's key.")
def study_score_cmd(
    votes: Annotated[list[Path], typer.Argument(metavar="VOTES.csv", help="One or more downloaded votes files.", show_default=False)],
    *,
    key: Annotated[Path, typer.Option(help="The study's key.json.")] = Path("study/key.json"),
    as_json: Annotated[bool, typer.Option("--json", help="Print the numbers as JSON.")] = False,
) -> None:
    _setup_logging(False)
    with _boundary():
        from .evaluate.study import format_score, score_study

        result = score_study(votes, key)
    if as_json:
        out.print_json(json.dumps(result))
    else:
        out.print(format_score(result))


@app.command("depth", help="Estimate each photo's depth: OUT/<stem>_depth.npy (metres), <stem>_depth.png (16-bit "
                           "millimetres, feed it back with --depth) and <stem>_depth_preview.png.")
def depth_cmd(
    photos: Annotated[list[Path], typer.Argument(metavar="PHOTO", help="The photos.", show_default=False)],
    *,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("depth"),
    depth_backend: Annotated[str, typer.Option(help="auto, learned, prior or hf.")] = "auto",
    depth_model: Annotated[Optional[str], typer.Option(help="Model for the hf backend.")] = None,
    fov: Annotated[Optional[float], typer.Option(help="Horizontal field of view in degrees [default: EXIF, else 60].")] = None,
) -> None:
    _setup_logging(False)
    with _boundary():
        from .config import CameraSettings, DepthSettings, ShotConfig
        from .export import write_depth_maps
        from .pipeline import estimate_depth

        cfg = ShotConfig(depth=DepthSettings(backend=depth_backend, model=depth_model),
                         camera=CameraSettings(fov=fov) if fov is not None else CameraSettings())
        for photo in photos:
            loaded, depth = estimate_depth(photo, cfg)
            paths = write_depth_maps(depth.z, out_dir, Path(photo).stem)
            err.print(f"  [green]✓[/] {photo} ({depth.source}) -> {', '.join(p.name for p in paths)}")


@app.command("calibrate", help="Read the camera from the photo's lines: pitch, roll, focal length and how "
                               "confident that is; writes OUT/<stem>_calibration.png (segments by direction, "
                               "the horizon) to check before trusting a shot, and <stem>_calibration.json.")
def calibrate_cmd(
    photo: Annotated[Path, typer.Argument(help="The photo.", show_default=False)],
    *,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("calibration"),
    fov: Annotated[Optional[float], typer.Option(help="Horizontal field of view in degrees, if known [default: EXIF, else from the lines].")] = None,
    focal_px: Annotated[Optional[float], typer.Option(help="Focal length in pixels, if known; overrides EXIF and --fov.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the vanishing-point search.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout.")] = False,
) -> None:
    _setup_logging(as_json)
    with _boundary("nothing was written"):
        from .config import CameraSettings, ShotConfig
        from .export import write_calibration
        from .pipeline import calibrate_photo

        if fov is not None and not 1 <= fov <= 170:
            raise InputError(f"--fov must be in [1, 170] degrees, got {fov}")
        if focal_px is not None and not focal_px > 0:
            raise InputError(f"--focal-px must be positive, got {focal_px}")
        _, work, camera = calibrate_photo(photo, ShotConfig(camera=CameraSettings(fov=fov, focal_px=focal_px),
                                                            seed=seed))
        paths = write_calibration(work, camera, out_dir, photo.stem)
    c, d = camera.calibration, camera.to_dict()
    if as_json:
        out.print_json(json.dumps({**d, "outputs": [str(p) for p in paths]}))
        return
    out.print(f"pitch {d['pitch_deg']:.1f} deg ({d['sources']['pitch']}), roll {d['roll_deg']:.1f} deg "
              f"({d['sources']['roll']}), focal {d['focal_px']:.0f} px ({d['sources']['focal']}), "
              f"confidence {c.confidence:.2f}")
    if c.note:
        out.print(f"note: {c.note}")
    if not c.usable:
        out.print("note: a shot on the learned depth then takes gravity from the depth network's up head, where "
                  "the depth shows a floor near that down (--pitch/--roll set it)")
    out.print(f"overlay: {paths[0]}")


@app.command("version", help="Print the version.")
def version_cmd() -> None:
    out.print(f"bouncecomp {__version__}")


BATCH_EXAMPLES = """
Examples:

\b
  bouncecomp batch plates/ --out shots --ball tennis
  bouncecomp batch 'plates/**/*.jpg' more.txt --out shots --workers 4
  bouncecomp batch plates/ --recursive --out /farm/shots --executor ray --address auto
  bouncecomp batch plates/ --out shots --dry-run
"""


@app.command("batch", help="Render many photos: folders, globs, .txt lists. Resumable (OUT/batch_manifest.json); "
                           "failures in OUT/failures.json; local worker processes or a Ray cluster.\n" + BATCH_EXAMPLES)
@shot_options
def batch_cmd(
    inputs: Annotated[list[str], typer.Argument(metavar="INPUT", help="Photos, folders, globs ('plates/*.jpg') or .txt files listing one path per line.", show_default=False)],
    *,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Output root; each shot goes to OUT/<stem>/.")] = Path("out"),
    recursive: Annotated[bool, typer.Option("--recursive", "-r", help="Also take the photos in sub-folders of a folder.")] = False,
    workers: Annotated[Optional[int], typer.Option("--workers", "-j", help="Worker processes (or Ray actors), each on one CPU core [default: one per core].")] = None,
    executor: Annotated[str, typer.Option(help="local (processes on this machine) or ray.")] = "local",
    address: Annotated[Optional[str], typer.Option(help="Ray cluster address, e.g. auto or ray://head:10001 [default: a local Ray instance].")] = None,
    force: Annotated[bool, typer.Option("--force", help="Render again the shots the manifest lists as done.")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="List what would be rendered and the output names; write nothing.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display; warnings, errors and the final table only.")] = False,
    shot: dict,
) -> None:
    _setup_logging(quiet)
    from . import batch
    from .workers import make_pool

    try:
        # The photos come from INPUT; the placeholder only satisfies build_config's single-photo check.
        cfg, _ = build_config(shot, Path())
        from .export import check_exports, check_output_root

        check_output_root(out_dir)
        check_exports(cfg.export)
        runner = make_pool(executor, workers, address)  # checks the flags before any photo is read
        plan = batch.plan_batch(inputs, variant_configs(cfg, shot["variants"]), out_dir,
                                recursive=recursive, force=force)
        for note in plan.notes:
            logging.getLogger("bouncecomp").warning(note)
        if dry_run:
            batch.print_plan(plan, out)
            return
        summary = batch.run_batch(plan, runner,
                                  reporter=None if quiet else batch.ProgressReporter(err, len(plan.run)),
                                  cache=shot["cache"] is not False)
    except typer.BadParameter:
        raise
    except KeyboardInterrupt:  # while reading the photos; run_batch reports an interrupted run itself
        err.print("[bold red]interrupted:[/] nothing was rendered")
        raise typer.Exit(130) from None
    except Exception as exc:  # noqa: BLE001 - the boundary; a failed shot never gets here, it is in the summary
        _fail(exc)
        return
    batch.print_summary(summary, err)
    if summary.interrupted:
        err.print("[bold red]interrupted:[/] finished shots are kept; run the same command again to resume")
        raise typer.Exit(130)
    raise typer.Exit(summary.exit_code)


# ---------------------------------------------------------------------------
# bouncecomp dataset ...: ProcRooms, the procedural training world (bouncecomp.synth)
# ---------------------------------------------------------------------------
DATASET_EXAMPLES = """
Examples:

\b
  bouncecomp dataset generate --out data/procrooms --n 50000 --config paper --workers 2
  bouncecomp dataset generate --out data/procrooms-ray --n 50000 --executor ray --address auto
  bouncecomp dataset annotate data/procrooms --depth-backend prior
  bouncecomp dataset annotate data/procrooms --depth-backend learned --scene product
  bouncecomp dataset show data/procrooms
"""

dataset_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None,
                          help="ProcRooms: procedural rooms rendered to RGB-D with true ball trajectories, "
                               "the training and test data of the depth and re-simulation networks.\n"
                               + DATASET_EXAMPLES)
app.add_typer(dataset_app, name="dataset")


def _dataset_call(fn, *args, **kwargs):
    """Run one library call at the CLI boundary: a BouncecompError is one line and its exit code."""
    with _boundary("finished shards are kept; run the same command again to resume"):
        return fn(*args, **kwargs)


@dataset_app.command("generate", help="Make (or resume) a data set: sharded .npz files and manifest.json in OUT. "
                                      "The same seed gives the same bytes whatever the worker count.\n"
                                      + DATASET_EXAMPLES)
def dataset_generate_cmd(
    *,
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Data set folder (created; re-run to resume).")],
    n: Annotated[int, typer.Option("--n", help="Number of samples (the paper: 50000).")],
    config: Annotated[str, typer.Option(help="paper (the paper's throws), product (varied throws, cameras, balls) or cluttered (product throws in lived-in rooms).")] = "paper",
    seed: Annotated[int, typer.Option(help="Seed of the whole data set.")] = 0,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes (local) or concurrent tasks (a private Ray instance).")] = 1,
    executor: Annotated[str, typer.Option(help="local (processes on this machine) or ray.")] = "local",
    address: Annotated[Optional[str], typer.Option(help="Ray cluster address, e.g. auto [default: a private local instance].")] = None,
    size: Annotated[str, typer.Option(help="Image size WIDTHxHEIGHT.")] = "160x120",
    shard_size: Annotated[int, typer.Option(help="Samples per shard file.")] = 1000,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    from .synth.dataset import generate

    s = _dataset_call(generate, out_dir, n=n, config=config, seed=seed, workers=workers, executor=executor,
                      address=address, size=size, shard_size=shard_size, progress=not quiet)
    err.print(f"[bold green]done[/] {s['samples']} samples in {s['shards']} shards -> {s['out']}/ "
              f"({len(s['generated'])} made, {len(s['skipped'])} already there; {s['samples_per_s']:.1f} samples/s)")


@dataset_app.command("annotate", help="Add each sample's estimated depth Z0 and the throw simulated on its mesh (X0), "
                                      "in DIR/annot/<backend>/, one folder per depth backend.\n" + DATASET_EXAMPLES)
def dataset_annotate_cmd(
    folder: Annotated[Path, typer.Argument(help="A data set folder made by `dataset generate`.", show_default=False)],
    *,
    depth_backend: Annotated[str, typer.Option(help="Depth backend: prior, hf or learned (file has no per-sample files).")] = "prior",
    depth_model: Annotated[Optional[str], typer.Option(help="Local folder or hub id of a transformers depth model (hf).")] = None,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes.")] = 1,
    scene: Annotated[str, typer.Option(help="raw (X0 on the estimated depth as it is, in annot/<backend>/) or product (X0 in the scene a shot builds: the floor held upright to the photo's gravity, the depth made consistent with it; in annot/<backend>-product/).")] = "raw",
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    from .synth.dataset import annotate

    s = _dataset_call(annotate, folder, depth_backend=depth_backend, model=depth_model, workers=workers,
                      progress=not quiet, scene=scene)
    err.print(f"[bold green]done[/] {s['backend']} ({s['scene']} scene): {s['simulated']} of {s['samples']} throws "
              f"simulated on the estimated depth -> {s['out']}/")


@dataset_app.command("show", help="Write a contact sheet of random samples with their trajectories (warm = early, "
                                  "cool = late) and the histogram of depth spans (the paper's Figure 4).\n"
                                  + DATASET_EXAMPLES)
def dataset_show_cmd(
    folder: Annotated[Path, typer.Argument(help="A data set folder made by `dataset generate`.", show_default=False)],
    *,
    out_dir: Annotated[Optional[Path], typer.Option("--out", "-o", help="Where the PNGs go [default: DIR/show].")] = None,
    count: Annotated[int, typer.Option(help="Samples on the contact sheet.")] = 16,
    seed: Annotated[int, typer.Option(help="Seed of the random pick.")] = 0,
) -> None:
    from .synth.show import show

    s = _dataset_call(show, folder, out=out_dir, count=count, seed=seed)
    err.print(f"[bold green]wrote[/] {s['contact_sheet']} and {s['depth_spans']} "
              f"(median depth span {s['median_depth_span_cm']:.0f} cm)")


def main(argv: Optional[list[str]] = None) -> None:
    """Console-script entry point."""
    app(args=argv, prog_name="bouncecomp")


if __name__ == "__main__":
    main()
