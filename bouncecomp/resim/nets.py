"""The networks of neural re-simulation, as the paper specifies them, plus its baselines.

Every network sees what the paper's networks see: a trajectory of T = 30 states
(1.5 s at 20 Hz) of the ball's centre in camera space, metres, and an image
encoding (ours: the pooled encoder features of the project's depth network).

Trajectories enter the networks relative to their first state (the throw's
start is known exactly; what needs correcting is the motion), and G predicts a
correction added to its input (a residual), which starts training at the
identity instead of at noise.
"""
from __future__ import annotations

import torch
from torch import nn

from .clip import DEPTH_STATS, HZ, T, ResimConfig, rescale_depth  # noqa: F401  (part of this module's interface)


def mlp(cin: int, cout: int, hidden: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    c = cin
    for _ in range(layers - 1):
        mods += [nn.Linear(c, hidden), nn.LeakyReLU(0.2)]
        c = hidden
    mods.append(nn.Linear(c, cout))
    return nn.Sequential(*mods)


def relative(x: torch.Tensor) -> torch.Tensor:
    """(B, T, 3) -> (B, T * 3): positions relative to the first state, flattened."""
    return (x - x[:, :1]).flatten(1)


class TrajectoryUpdate(nn.Module):
    """G_z(I, X): MLP([X, z]) -> encoding; MLP([encoding, image encoding]) -> X'.

    X enters as its shape (positions relative to the start) and, with ``cfg.g_sees_start``, its start too."""

    def __init__(self, cfg: ResimConfig = ResimConfig(), dims: int = 3, noise: bool = True):
        super().__init__()
        self.cfg, self.dims, self.noise = cfg, dims, noise
        self.encode = mlp(T * dims + (1 if noise else 0) + (dims if cfg.g_sees_start else 0), cfg.encoding,
                          cfg.hidden, cfg.layers)
        self.decode = mlp(cfg.encoding + cfg.image_size, T * dims, cfg.hidden, cfg.layers)
        nn.init.zeros_(self.decode[-1].weight)  # start at the identity: X' = X
        nn.init.zeros_(self.decode[-1].bias)

    def forward(self, image: torch.Tensor, x: torch.Tensor, z: torch.Tensor | None = None) -> torch.Tensor:
        """image (B, C), x (B, T, dims), z (B, 1) ~ N(0, 1) -> X' (B, T, dims)."""
        parts = [relative(x)]
        if self.noise:
            if z is None:
                z = torch.randn(len(x), 1, device=x.device)
            parts.append(z)
        if self.cfg.g_sees_start:
            parts.append(x[:, 0])
        h = self.encode(torch.cat(parts, 1))
        delta = self.decode(torch.cat([h, image], 1)).view(len(x), T, self.dims)
        delta = delta - delta[:, :1]  # the start state is known: never move it
        return x + delta


class Discriminator(nn.Module):
    """D(I, X): the same two-MLP shape, a real/fake logit out."""

    def __init__(self, cfg: ResimConfig = ResimConfig()):
        super().__init__()
        self.encode = mlp(T * 3 + 3, cfg.encoding, cfg.hidden, cfg.layers)
        self.decode = mlp(cfg.encoding + cfg.image_size, 1, cfg.hidden, cfg.layers)

    def forward(self, image: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """image (B, C), x (B, T, 3) -> (B,) logits. Sees the absolute start too (where in the room)."""
        h = self.encode(torch.cat([relative(x), x[:, 0]], 1))
        return self.decode(torch.cat([h, image], 1))[:, 0]


class DepthCorrection(nn.Module):
    """H(I, Z0, X0): MLP([image encoding, encoding of Z0, G(I, X0)]) -> (Z_min, Z_max) in metres."""

    def __init__(self, cfg: ResimConfig = ResimConfig()):
        super().__init__()
        self.net = mlp(cfg.image_size + DEPTH_STATS + T * 3 + 3, 2, cfg.hidden, cfg.layers)

    def forward(self, image: torch.Tensor, depth_stats: torch.Tensor, g_x0: torch.Tensor) -> torch.Tensor:
        """-> (B, 2): log-space prediction anchored on Z0's own range, so it starts at 'no change'."""
        out = self.net(torch.cat([image, depth_stats, relative(g_x0), g_x0[:, 0]], 1))
        log_min0, log_max0 = depth_stats[:, -2], depth_stats[:, -1]
        lo = log_min0 + out[:, 0]
        hi = torch.maximum(log_max0 + out[:, 1], lo + 1e-3)
        return torch.stack([lo.exp(), hi.exp()], 1)


class Regression(nn.Module):
    """The paper's 2D / 3D regression baselines: G's architecture without z, from the image and the throw.

    The trajectory input is replaced by the initial conditions (first two states,
    i.e. start and launch velocity), since these baselines do not simulate. The 3D
    one works in camera metres; the 2D one in image coordinates normalised to [0, 1]
    (``project_uv``), as the paper's "only two dimensions for input/output".
    """

    def __init__(self, cfg: ResimConfig = ResimConfig(), dims: int = 3):
        super().__init__()
        self.dims = dims
        self.encode = mlp(2 * dims, cfg.encoding, cfg.hidden, cfg.layers)
        self.decode = mlp(cfg.encoding + cfg.image_size, T * dims, cfg.hidden, cfg.layers)

    def forward(self, image: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        start = x0[:, :2, :self.dims]
        h = self.encode(torch.cat([start[:, 0], start[:, 1] - start[:, 0]], 1))
        return start[:, :1] + self.decode(torch.cat([h, image], 1)).view(len(x0), T, self.dims)


UV_REACH = (-1.0, 2.0)
"""``project_uv`` clips to this, as the evaluation's 2D L2 does (``trajectory_metrics.UV_REACH``): a state
near the camera plane would otherwise project to millions and swamp the 2D baseline's loss."""


def project_uv(x: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """(B, T, 3) camera points, (B, 6) fx, fy, cx, cy, width, height -> (B, T, 2) image coordinates / size,
    clipped to ``UV_REACH`` (off-screen counts as at most one image size beyond the edge)."""
    fx, fy, cx, cy, w, h = (intrinsics[:, i, None] for i in range(6))
    z = x[..., 2].clamp_min(1e-3)
    uv = torch.stack([(fx * x[..., 0] / z + cx) / w, (fy * x[..., 1] / z + cy) / h], -1)
    return uv.clamp(*UV_REACH)


def depth_statistics(z: torch.Tensor) -> torch.Tensor:
    """(B, N) valid depths per sample (metres) -> (B, DEPTH_STATS): quantiles of log depth, log min, log max."""
    lz = torch.log(z.clamp_min(1e-3))
    q = torch.quantile(lz, torch.linspace(0.02, 0.98, DEPTH_STATS - 2, device=z.device), dim=1).T
    return torch.cat([q, lz.min(1, keepdim=True).values, lz.max(1, keepdim=True).values], 1)


def energy_excess(x: torch.Tensor, gravity: torch.Tensor, hz: float = HZ, tol: float = 0.05) -> torch.Tensor:
    """(B, T, 3) trajectories, (B, 3) gravity -> (B, T - 2): by how much (J/kg) each interval after the
    first has more mechanical energy per unit mass than the first, beyond ``tol`` of the first's.

    A thrown ball only loses energy (to bounces, rolling, drag), so 0.5 |v|^2 + |g| h
    never exceeds its first interval's value; ``tol`` of that value (measured from the
    clip's lowest point) is allowed, as in the evaluation's speed-gain test, because
    chord velocities around a bounce are not exact. Velocity is an interval's chord
    velocity and h the mean height of its end states, which keeps free flight exactly
    constant.
    """
    g = gravity.norm(dim=-1, keepdim=True)
    h = (x * (-gravity / g)[:, None]).sum(-1)
    v = torch.diff(x, dim=1) * hz
    e = 0.5 * (v * v).sum(-1) + g * 0.5 * (h[:, 1:] + h[:, :-1])
    e0 = e[:, :1]
    return torch.relu(e[:, 1:] - e0 - tol * (e0 - g * h.min(1, keepdim=True).values).abs())


def energy_rise(x: torch.Tensor, gravity: torch.Tensor, hz: float = HZ, tol: float = 0.05) -> torch.Tensor:
    """(B,) the summed ``energy_excess`` of each trajectory: zero for every real ball."""
    return energy_excess(x, gravity, hz, tol).sum(1)


def l2_weight(epoch: int) -> float:
    """The paper's schedule: the L2 term falls by 0.5% of its start value per epoch, zero from epoch 200."""
    return max(0.0, 1.0 - 0.005 * epoch)
