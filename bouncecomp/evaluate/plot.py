"""Small line plots as PNG, drawn with Pillow (no plotting library needed at run time)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
            (140, 86, 75), (227, 119, 194), (127, 127, 127)]


def line_plot(series: dict[str, tuple[list[float], list[float]]], path: str | Path, *, title: str = "",
              xlabel: str = "", ylabel: str = "", log_y: bool = False, size: tuple[int, int] = (800, 480)) -> Path:
    """One PNG with a line per named (x, y) series, axes with min/max ticks, and a legend."""
    W, H = size
    left, right, top, bottom = 70, 20, 40, 50
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    pts = {k: (np.asarray(x, float), np.asarray(y, float)) for k, (x, y) in series.items() if len(x)}
    ys = np.concatenate([y[np.isfinite(y)] for _, y in pts.values()]) if pts else np.array([0.0, 1.0])
    xs = np.concatenate([x for x, _ in pts.values()]) if pts else np.array([0.0, 1.0])
    if log_y:
        ys = ys[ys > 0]
    tf = (lambda v: np.log10(np.maximum(v, 1e-12))) if log_y else (lambda v: v)
    y0, y1 = (float(tf(ys).min()), float(tf(ys).max())) if ys.size else (0.0, 1.0)
    x0, x1 = float(xs.min()), float(xs.max())
    if y1 - y0 < 1e-12:
        y0, y1 = y0 - 0.5, y1 + 0.5
    if x1 - x0 < 1e-12:
        x0, x1 = x0 - 0.5, x1 + 0.5

    def to_px(x, y):
        return (left + (x - x0) / (x1 - x0) * (W - left - right),
                H - bottom - (tf(y) - y0) / (y1 - y0) * (H - top - bottom))

    d.rectangle([left, top, W - right, H - bottom], outline=(0, 0, 0))
    d.text((left, 10), title, fill=(0, 0, 0))
    d.text((W // 2 - 30, H - 20), xlabel, fill=(0, 0, 0))
    d.text((5, top - 15), ylabel, fill=(0, 0, 0))
    fmt = (lambda v: f"{10 ** v:.3g}") if log_y else (lambda v: f"{v:.3g}")
    d.text((5, top), fmt(y1), fill=(0, 0, 0))
    d.text((5, H - bottom - 10), fmt(y0), fill=(0, 0, 0))
    d.text((left, H - bottom + 5), f"{x0:.3g}", fill=(0, 0, 0))
    d.text((W - right - 40, H - bottom + 5), f"{x1:.3g}", fill=(0, 0, 0))
    for i, (name, (x, y)) in enumerate(pts.items()):
        c = _COLOURS[i % len(_COLOURS)]
        keep = np.isfinite(y) & ((y > 0) if log_y else True)
        line = [to_px(a, b) for a, b in zip(x[keep], y[keep])]
        if len(line) > 1:
            d.line(line, fill=c, width=2)
        elif line:
            d.ellipse([line[0][0] - 2, line[0][1] - 2, line[0][0] + 2, line[0][1] + 2], fill=c)
        d.text((W - right - 200, top + 8 + 14 * i), f"— {name}", fill=c)
    path = Path(path)
    img.save(path)
    return path


def bar_plot(bars: dict[str, tuple], path: str | Path, *, title: str = "", size: tuple[int, int] = (800, 420)) -> Path:
    """Horizontal bars, one per name: ``name -> (value, low, high)`` (low/high None for no interval)."""
    W, H = size
    left, right, top = 170, 90, 40
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    d.text((10, 10), title, fill=(0, 0, 0))
    items = [(k, v) for k, v in bars.items() if v[0] is not None and np.isfinite(v[0])]
    hi_all = max([max(v[0], v[2] if v[2] is not None else v[0]) for _, v in items] + [1e-12])
    row = (H - top - 20) / max(len(items), 1)
    for i, (name, (value, lo, hi)) in enumerate(items):
        y = top + i * row
        x1 = left + value / hi_all * (W - left - right)
        d.rectangle([left, y + 3, max(left + 1, x1), y + row - 3], fill=_COLOURS[i % len(_COLOURS)])
        if lo is not None and hi is not None:
            a, b = (left + v / hi_all * (W - left - right) for v in (lo, hi))
            cy = y + row / 2
            d.line([(a, cy), (b, cy)], fill=(0, 0, 0), width=2)
            d.line([(a, cy - 4), (a, cy + 4)], fill=(0, 0, 0))
            d.line([(b, cy - 4), (b, cy + 4)], fill=(0, 0, 0))
        d.text((10, y + row / 2 - 6), name, fill=(0, 0, 0))
        d.text((W - right + 5, y + row / 2 - 6), f"{value:.3g}", fill=(0, 0, 0))
    path = Path(path)
    img.save(path)
    return path
