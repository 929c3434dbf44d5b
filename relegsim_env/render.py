"""Frames for people: terrain, fog, target area, units and mines as an RGB array (numpy only in the hot path)."""

from __future__ import annotations

from typing import Any

import numpy as np

from relegsim_env.core.rules import LAST_KNOWN_DECAY
from relegsim_env.core.sim import Simulation
from relegsim_env.core.terrain import COLORS

OWN_COLOR = np.array([30, 90, 255], dtype=np.uint8)
ENEMY_COLOR = np.array([230, 30, 30], dtype=np.uint8)
GHOST_COLOR = np.array([255, 150, 170], dtype=np.uint8)
TARGET_COLOR = np.array([255, 220, 0], dtype=np.uint8)
MINE_COLOR = np.array([40, 20, 20], dtype=np.uint8)

_human: dict[str, Any] = {}


def heat_colors(values: np.ndarray) -> np.ndarray:
    """Blue (low) → red (high) colours for values in [0, 1]."""
    v = np.clip(values, 0.0, 1.0)[..., None]
    return (np.array([40, 60, 230]) * (1 - v) + np.array([240, 50, 30]) * v).astype(np.uint8)


def render_frame(sim: Simulation, scale: int = 8, overlay: np.ndarray | None = None) -> np.ndarray:
    """The attacker's view of the battle: fogged cells darkened, true enemies shown only where detected.

    :param sim: the running simulation
    :param scale: pixels per cell
    :param overlay: optional ``(N, N)`` heatmap in [0, 1], blended over the terrain (e.g. a value map)
    """
    n = sim.size
    base = COLORS[sim.terrain.field].astype(np.float32)
    if overlay is not None:
        if overlay.shape != (n, n):
            raise ValueError(f"overlay must have shape {(n, n)}, got {overlay.shape}")
        base = 0.45 * base + 0.55 * heat_colors(overlay).astype(np.float32)
    if sim.level.fog:
        base[~sim.visible] *= 0.55
    cells = base.astype(np.uint8)
    cells[sim.known_mines] = MINE_COLOR
    frame = np.repeat(np.repeat(cells, scale, axis=0), scale, axis=1)
    x0, y0, x1, y1 = sim.scenario.target
    px0, py0, px1, py1 = x0 * scale, y0 * scale, (x1 + 1) * scale - 1, (y1 + 1) * scale - 1
    w = max(1, scale // 4)
    frame[py0 : py0 + w, px0 : px1 + 1] = TARGET_COLOR
    frame[py1 - w + 1 : py1 + 1, px0 : px1 + 1] = TARGET_COLOR
    frame[py0 : py1 + 1, px0 : px0 + w] = TARGET_COLOR
    frame[py0 : py1 + 1, px1 - w + 1 : px1 + 1] = TARGET_COLOR
    pad = max(1, scale // 5)

    def mark(x: int, y: int, color: np.ndarray, fill: float) -> None:
        size = scale - 2 * pad
        inner = max(1, round(size * fill))
        ys, xs = y * scale + pad, x * scale + pad
        frame[ys : ys + size, xs : xs + size] = 0
        off = (size - inner) // 2
        frame[ys + off : ys + off + inner, xs + off : xs + off + inner] = color

    for e in sim.enemies:
        age = sim.t - int(sim.last_seen[e.index])
        if e.alive and sim.detected[e.index]:
            mark(e.x, e.y, ENEMY_COLOR, 0.4 + 0.6 * e.strength / e.kind.strength)
        elif e.alive and age < LAST_KNOWN_DECAY:
            mark(int(sim.last_known[e.index, 0]), int(sim.last_known[e.index, 1]), GHOST_COLOR, 0.5)
    for u in sim.own:
        if u.alive:
            mark(u.x, u.y, OWN_COLOR, 0.4 + 0.6 * u.strength / u.kind.strength)
    return frame


def show_human(frame: np.ndarray, fps: int) -> None:
    """Show a frame in a matplotlib window (``pip install 'sb3-iobc[plots]'``); a no-op display without a screen."""
    try:
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("render_mode='human' needs matplotlib: pip install 'sb3-iobc[plots]'") from exc
    if "image" not in _human:
        fig, ax = plt.subplots()
        ax.axis("off")
        _human["fig"], _human["image"] = fig, ax.imshow(frame)
    else:
        _human["image"].set_data(frame)
    _human["fig"].canvas.draw_idle()
    plt.pause(1.0 / fps)


def close_human() -> None:
    if "fig" in _human:
        import matplotlib.pyplot as plt

        plt.close(_human.pop("fig"))
        _human.clear()
