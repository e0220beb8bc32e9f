"""Mesh + ball + throw -> Trajectory, with pybullet in DIRECT mode, in camera space.

Each World has a pybullet client of its own while it lives; a closed World's client is reset
(``resetSimulation``: no body, shape or setting is left) and kept for the next World in the
process, since connecting costs about 20 ms, twice a shot.
Gravity is the estimated gravity vector; there is no world frame.

Bullet combines the contact parameters of two bodies: restitution and sliding
friction as products, rolling and spinning friction as r0*f1 + r1*f0 (each
body's rolling term times the other's sliding friction). The scene body
therefore gets restitution 1, sliding friction 1 and rolling/spinning 0, and
the ball carries the *effective* values of the pair, so that a preset's number
means what its source measured:

- restitution = ball COR (against a rigid floor) x surface factor;
- sliding friction = geometric mean of the ball's and the surface's coefficients;
- rolling and spinning friction = (ball's + surface's dimensionless coefficient) x radius,
  because Bullet bounds the resisting angular impulse by coefficient x normal impulse,
  which makes its coefficient a length (the lever arm of the resisting force).
"""
from __future__ import annotations

import logging
import math
import os
import threading
from dataclasses import dataclass

import numpy as np

from typing import Optional

from .camera import Intrinsics, project, unproject
from .config import Ball, PhysicsSettings, Surface, Throw
from .errors import InputError, ShotError
from .geometry import Plane, SceneGeometry
from .quiet import c_output_silenced
from .trajectory import Trajectory

log = logging.getLogger("bouncecomp")

# Contact points closer than this count as touching (metres).
CONTACT_TOLERANCE = 1e-3
# Bullet ignores restitution below this impact speed; ours is low so small hops survive.
RESTITUTION_THRESHOLD = 0.05
# Bullet's default contact ERP pushes a penetrating ball out with extra velocity,
# which adds energy to every bounce (apex ratios ~10% above e^2 at 240 Hz). With it
# off, split-impulse position correction still resolves penetration without
# changing velocities, and measured apex ratios match e^2 within a few percent.
CONTACT_ERP = 0.0


@dataclass(frozen=True)
class Launch:
    """The resolved throw: where the ball starts and how it moves, camera space."""

    position: np.ndarray
    """(3,) metres."""
    velocity: np.ndarray
    """(3,) m/s."""
    spin: np.ndarray
    """(3,) rad/s."""
    notes: tuple[str, ...] = ()
    """Warnings raised while resolving (ball moved out of geometry, ...)."""
    continued: bool = False
    """A state the ball reached (a simulation continued from it), not a start someone picked: it may be
    hidden behind a nearer object (between a pole and the wall closed behind it), so only an overlap
    with the scene moves it."""


# The default start puts the ball's landing spot at most this far down the frame.
LANDING_MAX_ROW = 0.85


def default_start(K: Intrinsics, depth_z: np.ndarray, floor: Optional[Plane], radius: float,
                  start_uv: Optional[tuple[float, float]] = None) -> tuple[float, float, float]:
    """The paper's throw starts in front of the camera; ours also lets the user see the bounce.

    Returns (u, v, z): a pixel (centre column, 40% down, unless given) and the nearest
    depth along its ray whose floor spot below the ball is in view (a ball dropped
    at 1.5 m from a camera 1 m above the floor lands below the bottom edge of most
    photos). When that needs more room than the scene leaves in front of it, the
    start moves up the frame. Without a floor, or when nothing fits, 1.5 m (the
    paper's distance) or half-way to the scene surface.
    """
    rows = [start_uv[1]] if start_uv is not None else [f * (K.height - 1) for f in (0.4, 0.3, 0.2, 0.1)]
    u = start_uv[0] if start_uv is not None else K.cx
    best = None  # (row of the landing spot, u, v, z): the highest landing spot seen, if none is high enough
    for v in rows if floor is not None else []:
        scene_z = float(depth_z[int(round(v)), int(round(u))])
        ray = unproject(np.array([[u, v]]), np.array([1.0]), K)[0]
        for z in np.arange(0.5, min(6.0, scene_z - 4 * radius), 0.05):
            p = ray * z
            foot = p - floor.distance(p[None])[0] * floor.normal
            fu, fv = project(foot[None], K)[0]
            if not (np.isfinite(fv) and 0 <= fu <= K.width - 1 and fv <= K.height - 1):
                continue
            if fv <= LANDING_MAX_ROW * (K.height - 1):
                return float(u), float(v), float(z)
            if best is None or fv < best[0]:
                best = (fv, float(u), float(v), float(z))
    if best is not None:
        return best[1:]
    v = rows[0]
    scene_z = float(depth_z[int(round(v)), int(round(u))])
    return float(u), float(v), min(1.5, 0.5 * scene_z)


def resolve_throw(throw: Throw, K: Intrinsics, depth_z: np.ndarray, ball: Ball,
                  floor: Optional[Plane] = None) -> Launch:
    """Throw settings in photo pixels -> a camera-space launch (before the overlap check).

    ``K`` and ``depth_z`` are those of the processed image; ``throw`` pixels refer
    to the same image (the pipeline rescales full-photo pixels first).
    """
    if throw.start_point is not None:
        start = np.asarray(throw.start_point, dtype=np.float64)
        if start[2] <= ball.radius:
            raise InputError(f"--start-point must be in front of the camera (z > {ball.radius:.3f} m), "
                             f"got z = {start[2]}")
    else:
        if throw.start_uv is not None:
            u, v = throw.start_uv
            if not (0 <= u <= K.width - 1 and 0 <= v <= K.height - 1):
                raise InputError(f"--start {u:.0f},{v:.0f} is outside the photo ({K.width}x{K.height})")
        if throw.start_depth is not None:
            u, v = throw.start_uv if throw.start_uv is not None else (K.cx, 0.4 * (K.height - 1))
            zs = float(throw.start_depth)
            if zs <= ball.radius:
                raise InputError(f"--start-depth must exceed the ball radius ({ball.radius:.3f} m), got {zs}")
        else:
            u, v, zs = default_start(K, depth_z, floor, ball.radius, throw.start_uv)
        start = unproject(np.array([[u, v]]), np.array([zs]), K)[0]
    if throw.direction is not None:
        d = np.asarray(throw.direction, dtype=np.float64)
    elif throw.aim_uv is not None:
        target = unproject(np.array([throw.aim_uv]), np.array([start[2]]), K)[0]
        d = target - start
    else:
        d = start.copy()  # the paper: away from the camera centre
    n = np.linalg.norm(d)
    if n < 1e-9:
        raise InputError("the throw direction is zero (aim at a pixel other than the start)")
    if throw.speed < 0:
        raise InputError(f"--speed must be >= 0, got {throw.speed}")
    return Launch(start, d / n * throw.speed, np.asarray(throw.spin, dtype=np.float64))


_IDLE: list = []
"""(pid, client) of closed Worlds, reset and ready for the next; a forked process connects its own."""
_IDLE_MAX = 2
_IDLE_LOCK = threading.Lock()


def _connect():
    """A pybullet DIRECT client with no body in it: a closed World's, else a new one (what pybullet's
    import and connection print to the C stdout and stderr is silenced)."""
    with _IDLE_LOCK:
        while _IDLE:
            pid, client = _IDLE.pop()
            if pid == os.getpid():
                return client
    with c_output_silenced():
        import pybullet
        from pybullet_utils.bullet_client import BulletClient

        return BulletClient(connection_mode=pybullet.DIRECT)


def _release(client) -> None:
    """Reset ``client`` and keep it for the next World (or disconnect it when enough are kept)."""
    try:
        client.resetSimulation()
    except Exception:  # disconnected already
        return
    with _IDLE_LOCK:
        if len(_IDLE) < _IDLE_MAX:
            _IDLE.append((os.getpid(), client))
            return
    try:
        client.disconnect()
    except Exception:
        pass


class World:
    """A pybullet DIRECT client holding the static scene; closed on exit.

    ``simulate`` makes one per call; a caller that throws many balls into one scene
    (``bouncecomp place``) keeps one and passes it in: each throw adds its ball and
    removes it again, which gives the same trajectory bit for bit and skips building
    the mesh (most of a throw's time at 1280x720).
    """

    def __init__(self, geo: SceneGeometry, settings: PhysicsSettings):
        self.c = _connect()
        import pybullet  # imported (quietly) by _connect

        self.pb = pybullet
        try:
            self._build(geo, settings)
        except BaseException:
            self.close()
            raise

    def _build(self, geo: SceneGeometry, settings: PhysicsSettings) -> None:
        pybullet, c = self.pb, self.c
        c.setGravity(*map(float, geo.gravity))
        c.setTimeStep(1.0 / settings.substep_hz)
        c.setPhysicsEngineParameter(restitutionVelocityThreshold=RESTITUTION_THRESHOLD,
                                    numSolverIterations=50, deterministicOverlappingPairs=1,
                                    contactERP=CONTACT_ERP)
        self.bodies = []
        shape = c.createCollisionShape(pybullet.GEOM_MESH, vertices=geo.vertices.tolist(),
                                       indices=geo.faces.ravel().tolist(),
                                       flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH)
        self.bodies.append(c.createMultiBody(0, shape))
        if geo.floor is not None:
            # An unbounded floor under the visible one: the ball never falls through
            # a hole the discontinuity cuts left (the floor behind a chair).
            n = geo.floor.normal
            plane = c.createCollisionShape(pybullet.GEOM_PLANE, planeNormal=n.tolist())
            base = (-(geo.floor.offset + 0.002) * n).tolist()
            self.bodies.append(c.createMultiBody(0, plane, basePosition=base,
                                                 baseOrientation=[0, 0, 0, 1]))
        for b in self.bodies:
            c.changeDynamics(b, -1, restitution=1.0, lateralFriction=1.0,
                             rollingFriction=0.0, spinningFriction=0.0)

    def close(self):
        c, self.c = self.c, None
        if c is not None:
            _release(c)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def add_ball(self, ball: Ball, surface: Surface, position: np.ndarray) -> int:
        c = self.c
        shape = c.createCollisionShape(self.pb.GEOM_SPHERE, radius=ball.radius)
        body = c.createMultiBody(ball.mass, shape, basePosition=position.tolist())
        c.changeDynamics(
            body, -1,
            restitution=ball.restitution * surface.restitution,
            lateralFriction=math.sqrt(ball.lateral_friction * surface.lateral_friction),
            rollingFriction=(ball.rolling_friction + surface.rolling_friction) * ball.radius,
            spinningFriction=(ball.spinning_friction + surface.spinning_friction) * ball.radius,
            linearDamping=0.0, angularDamping=0.0,
            ccdSweptSphereRadius=0.9 * ball.radius,
        )
        return body

    def clearance(self, body: int, reach: float) -> float:
        """Signed distance from the ball's surface to the nearest scene surface within ``reach``."""
        d = reach
        for b in self.bodies:
            for pt in self.c.getClosestPoints(body, b, reach):
                d = min(d, pt[8])
        return d

    def blocked(self, a: np.ndarray, b: np.ndarray) -> float | None:
        """Fraction along segment a -> b of the first scene hit, or None."""
        hit = self.c.rayTest(a.tolist(), b.tolist())[0]
        return hit[2] if hit[0] in self.bodies else None


def place_ball(world: World, body: int, launch: Launch, radius: float) -> Launch:
    """Move a ball that starts inside or behind geometry towards the camera along its ray.

    A start picked in the photo that the scene hides is taken to be inside it (a depth given too far);
    a continued state (``launch.continued``) is where the ball is, and only leaves an overlap.
    """
    notes = list(launch.notes)
    p = launch.position.copy()
    ray = p / np.linalg.norm(p)
    frac = None if launch.continued else world.blocked(np.zeros(3), p + ray * radius)
    if frac is not None:
        dist = frac * (np.linalg.norm(p) + radius) - 1.5 * radius
        if dist <= radius:
            raise ShotError("the ball cannot start here: the scene is closer to the camera than the ball")
        notes.append(f"the start point was behind the scene surface; moved the ball to {dist:.2f} m along its ray")
        p = ray * dist
    world.c.resetBasePositionAndOrientation(body, p.tolist(), [0, 0, 0, 1])
    moved = 0.0
    while world.clearance(body, 2 * radius) < 0.002:
        moved += 0.25 * radius
        p = p - ray * 0.25 * radius
        if p[2] <= radius:
            raise ShotError("the ball cannot start here: it overlaps the scene all the way to the camera")
        world.c.resetBasePositionAndOrientation(body, p.tolist(), [0, 0, 0, 1])
    if moved:
        notes.append(f"the ball started inside the scene; moved {moved:.3f} m towards the camera")
    for n in notes[len(launch.notes):]:
        log.warning(n)
    return Launch(p, launch.velocity, launch.spin, tuple(notes), launch.continued)


def simulate(geo: SceneGeometry, ball: Ball, surface: Surface, launch: Launch,
             settings: PhysicsSettings, *, world: Optional[World] = None) -> tuple[Trajectory, Launch]:
    """Run the throw for ``settings.duration`` seconds; one sample per sub-step (t = 0 included).

    ``world``: a ``World`` of ``geo`` kept between calls (see ``World``); default: a fresh one.

    Quadratic air drag F = -1/2 rho C_d A |v| v is applied at every sub-step.
    (Buoyancy is left out on purpose: preset masses are of the ball's shell, and the
    buoyancy of an air-filled ball cancels the weight of the air inside it.)
    """
    if settings.duration <= 0 or settings.substep_hz <= 0:
        raise InputError("--duration and the sub-step rate must be positive")
    if world is None:
        with World(geo, settings) as fresh:
            return simulate(geo, ball, surface, launch, settings, world=fresh)
    steps = int(round(settings.duration * settings.substep_hz))
    drag_k = 0.5 * settings.air_density * ball.drag_coefficient * ball.area
    c = world.c
    c.setTimeStep(1.0 / settings.substep_hz)
    body = world.add_ball(ball, surface, launch.position)
    try:
        launch = place_ball(world, body, launch, ball.radius)
        c.resetBaseVelocity(body, launch.velocity.tolist(), launch.spin.tolist())
        pos = np.empty((steps + 1, 3))
        quat = np.empty((steps + 1, 4))
        touch = np.zeros(steps + 1, dtype=bool)

        # The client's calls looked up once: each lookup on a BulletClient makes a new partial, and a
        # throw makes thousands of calls.
        get_pose, get_velocity, world_frame = c.getBasePositionAndOrientation, c.getBaseVelocity, c.WORLD_FRAME
        push, step, detect, contacts = c.applyExternalForce, c.stepSimulation, c.performCollisionDetection, \
            c.getContactPoints

        def record(i):
            p, q = get_pose(body)
            pos[i], quat[i] = p, q
            # The contact manifold stepSimulation leaves behind was found at the
            # positions *before* its integration step; detect again so the flag
            # belongs to this state (otherwise every contact lands one sample late,
            # on a state already 1-2 cm above the floor).
            detect()
            points = [pt for b in world.bodies for pt in contacts(body, b)]
            touch[i] = any(pt[8] <= CONTACT_TOLERANCE for pt in points)
            # Bullet resolves a contact over a few sub-steps, so at impact the ball
            # sits up to ~1 cm inside the surface. The recorded (shown) state is put
            # back on the surface along the contact normal; the simulation itself
            # is left alone. The largest such correction goes into the metadata.
            deepest = min(points, key=lambda pt: pt[8], default=None)
            if deepest is not None and deepest[8] < 0:
                pos[i] -= np.asarray(deepest[7]) * deepest[8]
                corrections.append(-deepest[8])

        corrections: list[float] = [0.0]
        record(0)
        for i in range(1, steps + 1):
            v = np.array(get_velocity(body)[0])
            speed = float(np.linalg.norm(v))
            if speed > 0 and drag_k > 0:
                centre = get_pose(body)[0]  # at the centre of mass: no torque
                push(body, -1, (-drag_k * speed * v).tolist(), centre, world_frame)
            step()
            record(i)
    finally:
        c.removeBody(body)  # the world is the scene again, for the next throw
    t = np.arange(steps + 1) / settings.substep_hz
    meta = {"stage": "physics", "substep_hz": settings.substep_hz,
            "contact_correction_m": round(float(max(corrections)), 5)}
    return Trajectory(t, pos, quat, touch, meta), launch
