"""Scenario generation: terrain, target area, start zone, defender positions and minefields for one level.

Three scenario sets (paper §3.4), selected by name:

* ``"train"``: a fresh random scenario per reset, drawn from the env's seeded generator;
* ``"validation"``: a fixed, held-out list of scenarios per level (seeded from their own namespace, never
  produced by the training stream) that tests competence;
* ``"operations"``: fixed scenarios of the operations-tier levels only, the large joint operations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from relegsim_env.core.levels import LEVELS, Level
from relegsim_env.core.terrain import FIELD_TYPES, FOREST, HILL, OPEN, URBAN, WATER, Terrain, generate_terrain

_GIVES_COVER = np.isin(np.arange(len(FIELD_TYPES)), (FOREST, HILL, URBAN))  # where defenders prefer to stand

SCENARIO_SETS = ("train", "validation", "operations")
VALIDATION_SCENARIOS_PER_LEVEL = 32
_VALIDATION_NAMESPACE = 0x7A11D
_OPERATIONS_NAMESPACE = 0x0B5


@dataclass
class Scenario:
    """Everything a new episode starts from.

    :param level: the level row it was generated for
    :param terrain: the map
    :param target: ``(x0, y0, x1, y1)`` inclusive bounds of the target area
    :param own_cells: start cells of the attacker's units, in unit-index order
    :param enemy_cells: start cells of the defender's units
    :param reinforcement_cells: arrival cells of the defender's reinforcements
    :param minefields: centres of the defender's minefields
    :param approach: unit vector from the start zone towards the target
    """

    level: Level
    terrain: Terrain
    target: tuple[int, int, int, int]
    own_cells: list[tuple[int, int]]
    enemy_cells: list[tuple[int, int]]
    reinforcement_cells: list[tuple[int, int]]
    minefields: list[tuple[int, int]]
    approach: tuple[float, float]

    @property
    def target_center(self) -> tuple[int, int]:
        x0, y0, x1, y1 = self.target
        return (x0 + x1) // 2, (y0 + y1) // 2


def scenario_rng(scenario_set: str, level: int, index: int) -> np.random.Generator:
    """The generator of a fixed (validation/operations) scenario; independent of any training seed."""
    namespace = _VALIDATION_NAMESPACE if scenario_set == "validation" else _OPERATIONS_NAMESPACE
    return np.random.default_rng([namespace, level, index])


def operations_levels() -> tuple[int, ...]:
    return tuple(lv.index for lv in LEVELS if lv.tier == "operations")


def _pick_cells(
    rng: np.random.Generator, box: tuple[int, int, int, int], ok: np.ndarray, count: int, prefer: np.ndarray | None = None
) -> list[tuple[int, int]]:
    """``count`` distinct cells inside ``box`` where ``ok``; cells where ``prefer`` holds come first."""
    x0, y0, x1, y1 = box
    ys, xs = np.nonzero(ok[y0 : y1 + 1, x0 : x1 + 1])
    order = rng.permutation(len(xs))  # a random order of the candidates ...
    xs, ys = xs[order] + x0, ys[order] + y0
    if prefer is not None:  # ... with the preferred ones first (a stable sort keeps the random order within each)
        first = np.argsort(~prefer[ys, xs], kind="stable")
        xs, ys = xs[first], ys[first]
    return list(zip(xs[:count].tolist(), ys[:count].tolist(), strict=True))


def _box(cx: int, cy: int, r: int, n: int) -> tuple[int, int, int, int]:
    return max(0, cx - r), max(0, cy - r), min(n - 1, cx + r), min(n - 1, cy + r)


def generate_scenario(level: Level, size: int, rng: np.random.Generator, terrain: Terrain | None = None) -> Scenario:
    """Generate a reachable scenario of ``level`` on a ``size x size`` map (or on a user-given ``terrain``)."""
    n = terrain.size if terrain is not None else size
    r = level.target_radius
    angle = rng.choice([0.0, 0.5, 1.0, 1.5]) * np.pi + rng.uniform(-0.35, 0.35)
    direction = np.array([np.cos(angle), np.sin(angle)])
    margin = r + 3
    span = level.target_distance * n
    center = np.array([n / 2, n / 2])
    start = center - direction * span / 2
    goal = center + direction * span / 2
    start = np.clip(start + rng.uniform(-2, 2, 2), 3, n - 4).astype(int)
    goal = np.clip(goal + rng.uniform(-2, 2, 2), margin, n - 1 - margin).astype(int)
    sx, sy = int(start[0]), int(start[1])
    gx, gy = int(goal[0]), int(goal[1])
    target = _box(gx, gy, r, n)
    start_box = _box(sx, sy, 3 if len(level.own) > 3 else 2, n)
    behind = np.clip(goal + direction * max(4, n // 8), 1, n - 2).astype(int)
    reinf_box = _box(int(behind[0]), int(behind[1]), 2, n)

    if terrain is None:
        # A second road crosses the map so the defender's side has routes too.
        side = rng.integers(n)
        cross = (
            ((0, int(side)), (n - 1, int(rng.integers(n))))
            if rng.random() < 0.5
            else ((int(side), 0), (int(rng.integers(n)), n - 1))
        )
        terrain = generate_terrain(
            rng, n, level.terrain, roads=[((sx, sy), (gx, gy)), cross], clear=[target, start_box, reinf_box]
        )
    else:
        field = terrain.field.copy()
        for x0, y0, x1, y1 in (target, start_box):
            sub = field[y0 : y1 + 1, x0 : x1 + 1]
            sub[sub == WATER] = OPEN
        terrain = Terrain(field, terrain.elevation)
    reach = terrain.reachable_from(sx, sy)
    if not reach[gy, gx]:
        raise ValueError("the target area is not reachable from the start zone on this terrain")
    own_cells = _pick_cells(rng, start_box, reach, len(level.own))
    cover = _GIVES_COVER[terrain.field]
    enemy_cells = _pick_cells(rng, target, reach, len(level.enemies), prefer=cover)
    reinforcement_cells = _pick_cells(rng, reinf_box, reach, len(level.reinforcements))
    if len(own_cells) < len(level.own) or len(enemy_cells) < len(level.enemies):
        raise RuntimeError(f"level {level.index}: not enough free cells to place the units on a {n}x{n} map")
    while len(reinforcement_cells) < len(level.reinforcements):  # tiny maps: arrive inside the area
        reinforcement_cells.append(enemy_cells[len(reinforcement_cells) % len(enemy_cells)])
    minefields = []
    for _ in range(level.defender_mines):
        along = rng.uniform(r + 2.5, r + 6.0)
        offset = rng.uniform(-r - 2, r + 2)
        mx = gx - direction[0] * along - direction[1] * offset
        my = gy - direction[1] * along + direction[0] * offset
        minefields.append((int(np.clip(mx, 0, n - 1)), int(np.clip(my, 0, n - 1))))
    return Scenario(
        level=level,
        terrain=terrain,
        target=target,
        own_cells=own_cells,
        enemy_cells=enemy_cells,
        reinforcement_cells=reinforcement_cells,
        minefields=minefields,
        approach=(float(direction[0]), float(direction[1])),
    )
