"""Drawing: ``rgb_array`` frames (pure numpy) and whole-episode trajectory PNGs (matplotlib).

Both take the plain ``scene`` dict that every task's ``scene(state, index)`` returns, so the
renderer knows nothing about task internals.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

PIXELS_PER_UNIT = {"point": 200.0, "parking": 20.0}
COLOURS = {
    "background": (245, 245, 240), "border": (60, 60, 60), "target": (90, 180, 90),
    "zone": (220, 70, 60), "agent": (40, 90, 200), "heading": (10, 20, 60),
    "barrier": (120, 120, 120), "slot": (90, 180, 90), "wall": (150, 150, 150),
}


class _Canvas:
    """An RGB image over a world rectangle, with y pointing up."""

    def __init__(self, xmin: float, xmax: float, ymin: float, ymax: float, scale: float):
        self.width = round((xmax - xmin) * scale)
        self.height = round((ymax - ymin) * scale)
        self.image = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self.image[:] = COLOURS["background"]
        cols = xmin + (np.arange(self.width) + 0.5) / scale
        rows = ymax - (np.arange(self.height) + 0.5) / scale
        self.x, self.y = np.meshgrid(cols, rows)
        self.scale = scale

    def paint(self, mask: np.ndarray, colour: tuple[int, int, int]) -> None:
        self.image[mask] = colour

    def disk(self, cx: float, cy: float, r: float, colour: tuple[int, int, int]) -> None:
        dx, dy = self.x - cx, self.y - cy
        self.paint(dx * dx + dy * dy <= r * r, colour)

    def rect(self, xmin: float, xmax: float, ymin: float, ymax: float,
             colour: tuple[int, int, int], outline: bool = False) -> None:
        inside = (self.x >= xmin) & (self.x <= xmax) & (self.y >= ymin) & (self.y <= ymax)
        if outline:
            w = 1.5 / self.scale
            inner = ((self.x >= xmin + w) & (self.x <= xmax - w) & (self.y >= ymin + w)
                     & (self.y <= ymax - w))
            inside &= ~inner
        self.paint(inside, colour)

    def polygon(self, corners: Sequence[tuple[float, float]], colour: tuple[int, int, int]) -> None:
        """Fill a convex polygon given counter-clockwise or clockwise corners."""
        pts = np.asarray(corners, dtype=np.float64)
        signs = []
        for i in range(len(pts)):
            (x0, y0), (x1, y1) = pts[i], pts[(i + 1) % len(pts)]
            signs.append((x1 - x0) * (self.y - y0) - (y1 - y0) * (self.x - x0))
        s = np.stack(signs)
        self.paint(np.asarray((s >= 0).all(axis=0) | (s <= 0).all(axis=0)), colour)

    def segment(self, x0: float, y0: float, x1: float, y1: float,
                colour: tuple[int, int, int], width: float) -> None:
        dx, dy = x1 - x0, y1 - y0
        length2 = dx * dx + dy * dy
        t = np.clip(((self.x - x0) * dx + (self.y - y0) * dy) / max(length2, 1e-12), 0.0, 1.0)
        gx, gy = self.x - x0 - t * dx, self.y - y0 - t * dy
        self.paint(gx * gx + gy * gy <= width * width, colour)


def render_frame(scene: dict[str, Any]) -> np.ndarray:
    """Draw one scene as an ``(H, W, 3)`` uint8 image (field, target, zones/barriers, agent)."""
    if scene["kind"] == "point":
        f = scene["field"]
        canvas = _Canvas(-f, f, -f, f, PIXELS_PER_UNIT["point"])
        canvas.rect(-f, f, -f, f, COLOURS["border"], outline=True)
        tx, ty = scene["target"]
        canvas.disk(tx, ty, scene["target_radius"], COLOURS["target"])
        for cx, cy in scene["zones"]:
            canvas.disk(cx, cy, scene["zone_radius"], COLOURS["zone"])
        ax, ay = scene["agent"]
        canvas.disk(ax, ay, 0.03, COLOURS["agent"])
        h = scene["heading"]
        canvas.segment(ax, ay, ax + 0.06 * np.cos(h), ay + 0.06 * np.sin(h), COLOURS["heading"],
                       0.008)
        return canvas.image
    if scene["kind"] == "parking":
        xmin, xmax, ymin, ymax = scene["lot"]
        canvas = _Canvas(xmin, xmax, ymin, ymax, PIXELS_PER_UNIT["parking"])
        canvas.rect(xmin, xmax, scene["wall_y"], ymax, COLOURS["wall"])
        for bx0, bx1, by0, by1 in scene["barriers"]:
            canvas.rect(bx0, bx1, by0, by1, COLOURS["barrier"])
        sx0, sx1, sy0, sy1 = scene["slot"]
        canvas.rect(sx0, sx1, sy0, sy1, COLOURS["slot"], outline=True)
        canvas.rect(xmin, xmax, ymin, ymax, COLOURS["border"], outline=True)
        canvas.polygon(scene["footprint"], COLOURS["agent"])
        x, y, theta = scene["pose"]
        canvas.segment(x, y, x + 3.0 * np.cos(theta), y + 3.0 * np.sin(theta), COLOURS["heading"],
                       0.15)
        return canvas.image
    raise ValueError(f"scene kind must be 'point' or 'parking', got {scene['kind']!r}")


def plot_trajectory(
    scene: dict[str, Any],
    positions: np.ndarray,
    path: str | Path,
    title: str | None = None,
    footprints: Sequence[Sequence[tuple[float, float]]] | None = None,
) -> Path:
    """Plot one episode: the scene at its start, the path, start and end; save a PNG.

    ``positions`` is ``(T + 1, 2)``, the agent's position at reset and after every step.
    ``footprints`` (Parking) are car outlines drawn faintly along the way.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle

    fig, ax = plt.subplots(figsize=(6.5, 5) if scene["kind"] == "point" else (8.5, 5))
    if scene["kind"] == "point":
        f = scene["field"]
        ax.add_patch(Rectangle((-f, -f), 2 * f, 2 * f, fill=False, color="0.3"))
        ax.add_patch(Circle(scene["target"], scene["target_radius"], color="tab:green",
                            alpha=0.6, label="target"))
        for i, centre in enumerate(scene["zones"]):
            ax.add_patch(Circle(centre, scene["zone_radius"], color="tab:red", alpha=0.5,
                                label="danger zone" if i == 0 else None))
        ax.set_xlim(-f * 1.05, f * 1.05)
        ax.set_ylim(-f * 1.05, f * 1.05)
    else:
        xmin, xmax, ymin, ymax = scene["lot"]
        ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, color="0.3"))
        ax.add_patch(Rectangle((xmin, scene["wall_y"]), xmax - xmin, ymax - scene["wall_y"],
                               color="0.6", label="wall"))
        for i, (bx0, bx1, by0, by1) in enumerate(scene["barriers"]):
            ax.add_patch(Rectangle((bx0, by0), bx1 - bx0, by1 - by0, color="0.45",
                                   label="parked car" if i == 0 else None))
        sx0, sx1, sy0, sy1 = scene["slot"]
        ax.add_patch(Rectangle((sx0, sy0), sx1 - sx0, sy1 - sy0, fill=False, color="tab:green",
                               lw=2, label="slot"))
        for corners in footprints or ():
            ax.add_patch(Polygon(corners, closed=True, fill=False, color="tab:blue", alpha=0.3))
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
    ax.plot(positions[:, 0], positions[:, 1], "-", color="tab:blue", lw=1.5, label="path")
    ax.plot(*positions[0], "o", color="black", label="start")
    ax.plot(*positions[-1], "x", color="tab:blue", ms=9, label="end")
    ax.set_aspect("equal")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    if title:
        ax.set_title(title, fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
