"""Terrain of the simulation: field types and their effects, seeded map generation, paths and line of sight.

Everything the rest of the simulation needs from the map is precomputed here once per scenario
(static planes, the movement graph) so the per-step work stays small.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from relegsim_env.core import kernels

INF = math.inf
PATH_SLOTS = 64  # path fields a terrain keeps (one per move goal; emptied when full)
VIEW_SLOTS = 256  # view sheds a terrain keeps (one per observer cell and range; emptied when full)


@dataclass(frozen=True)
class FieldType:
    """One kind of terrain cell.

    :param code: integer stored in the field-type raster
    :param name: human name (also accepted in user rasters' legends)
    :param move_cost: movement points to enter the cell (``inf``: impassable for ground units)
    :param cover: fraction of incoming damage absorbed by a unit standing here
    :param concealment: fraction by which the cell shortens the range at which a unit here is detected
    :param los_block: how much a cell between observer and target obstructs the view (a line is blocked at 1.0)
    :param color: RGB used by the renderer
    """

    code: int
    name: str
    move_cost: float
    cover: float
    concealment: float
    los_block: float
    color: tuple[int, int, int]


OPEN, ROAD, AGRICULTURE, FOREST, HILL, WATER, URBAN = range(7)

FIELD_TYPES: tuple[FieldType, ...] = (
    FieldType(OPEN, "open", 1.0, 0.0, 0.0, 0.0, (196, 208, 150)),
    FieldType(ROAD, "road", 0.5, 0.0, 0.0, 0.0, (150, 150, 150)),
    FieldType(AGRICULTURE, "agriculture", 1.25, 0.1, 0.15, 0.05, (226, 204, 122)),
    FieldType(FOREST, "forest", 2.0, 0.4, 0.6, 0.34, (46, 112, 52)),
    FieldType(HILL, "hill", 1.6, 0.25, 0.2, 0.0, (150, 118, 82)),
    FieldType(WATER, "water", INF, 0.0, 0.0, 0.0, (64, 112, 200)),
    FieldType(URBAN, "urban", 1.2, 0.5, 0.5, 0.5, (120, 96, 96)),
)
FIELD_BY_NAME = {f.name: f for f in FIELD_TYPES}

MOVE_COST = np.array([f.move_cost for f in FIELD_TYPES], dtype=np.float64)
COVER = np.array([f.cover for f in FIELD_TYPES], dtype=np.float32)
CONCEALMENT = np.array([f.concealment for f in FIELD_TYPES], dtype=np.float32)
LOS_BLOCK = np.array([f.los_block for f in FIELD_TYPES], dtype=np.float32)
COLORS = np.array([f.color for f in FIELD_TYPES], dtype=np.uint8)
ROAD_BUILD_COST = np.where(np.isfinite(MOVE_COST), MOVE_COST, 12.0)  # what laying a road costs: water = a bridge


@dataclass(frozen=True)
class TerrainParams:
    """How a generated map looks; every level sets these (see :mod:`relegsim_env.core.levels`).

    :param forest: share of land covered by forest patches
    :param agriculture: share of land covered by fields
    :param hills: share of land above the hill line
    :param lakes: share of the map under lakes
    :param river: whether a river crosses the map (crossable only at bridges)
    :param urban: number of small villages along the roads
    """

    forest: float = 0.1
    agriculture: float = 0.15
    hills: float = 0.08
    lakes: float = 0.0
    river: bool = False
    urban: int = 0


def value_noise(rng: np.random.Generator, n: int, octaves: tuple[int, ...] = (4, 8, 16)) -> np.ndarray:
    """Smooth fractal noise in [0, 1] on an ``n x n`` grid (bilinear value noise, summed over octaves)."""
    out = np.zeros((n, n), dtype=np.float64)
    total = 0.0
    for i, cells in enumerate(octaves):
        grid = rng.random((cells + 1, cells + 1))
        weights = _interpolation(n, cells)
        layer = weights @ grid @ weights.T  # bilinear interpolation is separable: rows, then columns
        weight = 0.5**i
        out += weight * layer
        total += weight
    out /= total
    lo, hi = out.min(), out.max()
    return (out - lo) / max(hi - lo, 1e-9)


@lru_cache(maxsize=32)
def _interpolation(n: int, cells: int) -> np.ndarray:
    """``(n, cells + 1)`` weights that sample a lattice of ``cells`` intervals at ``n`` points, smoothstep-eased."""
    coords = np.linspace(0, cells, n, endpoint=False)
    i0 = coords.astype(int)
    f = coords - i0
    f = f * f * (3 - 2 * f)  # smoothstep avoids visible grid lines
    weights = np.zeros((n, cells + 1))
    weights[np.arange(n), i0] = 1 - f
    weights[np.arange(n), i0 + 1] = f
    weights.setflags(write=False)
    return weights


def _quantile_mask(values: np.ndarray, share: float, allowed: np.ndarray) -> np.ndarray:
    """The ``share`` of allowed cells with the highest values."""
    if share <= 0 or not allowed.any():
        return np.zeros_like(allowed)
    candidates = values[allowed]
    # The cells at or above the (1 - share) quantile: with linear interpolation that threshold lies between two
    # neighbouring order statistics, so the cells at or above it are those at or above the upper one.
    q = (1.0 - min(share, 1.0)) * (candidates.size - 1)
    k = min(math.ceil(q), candidates.size - 1)
    threshold = np.partition(candidates, k)[k]
    return allowed & (values >= threshold)


class Terrain:
    """A square map of field types with elevation, and everything derived from it that never changes.

    :param field: ``(n, n)`` int raster of field-type codes (row = y, column = x)
    :param elevation: ``(n, n)`` float raster in [0, 1]; derived from the field types when omitted
    """

    def __init__(self, field: np.ndarray, elevation: np.ndarray | None = None) -> None:
        field = np.asarray(field)
        if field.ndim != 2 or field.shape[0] != field.shape[1]:
            raise ValueError(f"terrain raster must be square 2-D, got shape {field.shape}")
        if not 16 <= field.shape[0] <= 64:
            raise ValueError(f"map size must be between 16 and 64, got {field.shape[0]}")
        if field.min() < 0 or field.max() >= len(FIELD_TYPES):
            raise ValueError(f"field codes must be in 0..{len(FIELD_TYPES) - 1}, got {field.min()}..{field.max()}")
        self.size = n = int(field.shape[0])
        self.field = field.astype(np.int8)
        if elevation is None:
            elevation = np.where(self.field == HILL, 0.8, 0.3).astype(np.float64)
        self.elevation = np.clip(np.asarray(elevation, dtype=np.float32), 0.0, 1.0)
        if self.elevation.shape != self.field.shape:
            raise ValueError("elevation must have the same shape as the field raster")
        self.move_cost = MOVE_COST[self.field]
        self.passable = np.isfinite(self.move_cost)
        self.cover = COVER[self.field]
        self.concealment = CONCEALMENT[self.field]
        self.los_block = LOS_BLOCK[self.field]
        self._nbr, self._step_cost = kernels.movement_table(self.move_cost, True)
        self._step_range = np.array(kernels.step_range(self._nbr, self._step_cost))
        # The path-field cache (kernels.path_slot): fields, next steps, exact-up-to bounds, slot per goal, slots used.
        # np.empty only reserves the slots; a slot's pages are touched when a field is first written into it.
        self.paths = (
            np.empty((PATH_SLOTS, n * n)),
            np.empty((PATH_SLOTS, n * n), dtype=np.int32),
            np.empty(PATH_SLOTS),
            np.full(n * n, -1, dtype=np.int64),
            np.zeros(1, dtype=np.int64),
        )
        # What the compiled movement reads (relegsim_env.core.rules.move).
        self.movement = (self.los_block, self.elevation, self.move_cost, self._nbr, self._step_cost, self._step_range)
        # The view-shed cache (kernels.add_view): rasters, an open-addressing table of (cell, radius) keys, slots used.
        self.views = (
            np.empty((VIEW_SLOTS, n, n), dtype=bool),
            np.full(4 * VIEW_SLOTS, -1, dtype=np.int64),
            np.zeros(4 * VIEW_SLOTS, dtype=np.int64),
            np.zeros(1, dtype=np.int64),
        )

    # ------------------------------------------------------------------ movement
    def distances_to(self, cell: int, near: int | None = None, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Path costs from every cell to ``cell`` and each cell's next step towards it (-9999: none). Cached.

        With ``near`` the field only needs to be exact up to the cost of cell ``near`` plus ``margin`` (a unit
        at ``near`` walking towards ``cell`` reads nothing farther); cells beyond that may read ``inf``. Every
        value it does hold equals the complete field's, so callers see the same paths either way. The cache is
        :attr:`paths` (:func:`relegsim_env.core.kernels.path_slot`), which the compiled movement shares; this
        returns copies, since a slot is overwritten when its field is extended.
        """
        s = kernels.path_slot(
            self._nbr, self._step_cost, self._step_range, self.paths, cell, -1 if near is None else near, margin
        )
        return self.paths[0][s].copy(), self.paths[1][s].copy()

    def nearest_passable(self, x: int, y: int) -> tuple[int, int]:
        """The passable cell closest (straight line) to ``(x, y)``."""
        if self.passable[y, x]:
            return x, y
        ys, xs = np.mgrid[0 : self.size, 0 : self.size]
        d = (xs - x) ** 2 + (ys - y) ** 2
        d = np.where(self.passable, d, np.iinfo(np.int64).max)
        k = int(np.argmin(d))
        return k % self.size, k // self.size

    def reachable_from(self, x: int, y: int) -> np.ndarray:
        """Boolean raster of cells a ground unit can reach from ``(x, y)``."""
        return kernels.flood_fill(self._nbr, y * self.size + x).reshape(self.size, self.size)

    # ------------------------------------------------------------------ sight
    def line_of_sight(self, ax: int, ay: int, bx: int, by: int) -> bool:
        """Whether an observer at ``a`` sees cell ``b`` (forest/urban in between and higher ground block).

        The rule is :func:`relegsim_env.core.kernels.mutual_sight`, the same from either end.
        """
        return bool(kernels.mutual_sight(self.los_block, self.elevation, ax, ay, bx, by))

    def view(self, x: int, y: int, radius: int) -> np.ndarray:
        """Boolean raster of the cells seen from ``(x, y)`` within ``radius`` (the simulation or-s cached ones in
        :func:`kernels.add_view`)."""
        return kernels.view_shed(self.los_block, self.elevation, x, y, radius)

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_file(cls, path: str | Path) -> Terrain:
        """Load a user raster of field types: a ``.npy`` of codes, or a palette/RGB ``.png`` in the renderer's colours.

        The PNG path needs matplotlib (``pip install sb3-iobc[plots]``) to decode the image.
        """
        path = Path(path)
        if path.suffix == ".npy":
            return cls(np.load(path, allow_pickle=False))
        if path.suffix == ".png":
            try:
                import matplotlib.image as mpimg
            except ImportError as exc:  # pragma: no cover - depends on the install
                raise ImportError("loading PNG rasters needs matplotlib: pip install 'sb3-iobc[plots]'") from exc
            rgb = (mpimg.imread(path)[..., :3] * 255).astype(np.int64)
            dist = ((rgb[:, :, None, :] - COLORS[None, None].astype(np.int64)) ** 2).sum(-1)
            return cls(np.argmin(dist, axis=-1))
        raise ValueError(f"unsupported terrain file {path.name!r}: use a .npy of field codes or a .png")


def _carve_road(field: np.ndarray, elevation: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> None:
    """Lay a road along the cheapest 4-connected route between two cells; water on the way becomes a bridge."""
    n = field.shape[0]
    cost = ROAD_BUILD_COST[field] + 2.0 * elevation
    s, g = start[1] * n + start[0], goal[1] * n + goal[0]
    nbr, step_cost = kernels.movement_table(cost, False)
    _, pred, _ = kernels.shortest_paths(nbr, step_cost, *kernels.step_range(nbr, step_cost), g, s, 0.0)
    field.flat[kernels.path_cells(pred, s, g)] = ROAD


def generate_terrain(
    rng: np.random.Generator,
    size: int,
    params: TerrainParams,
    roads: list[tuple[tuple[int, int], tuple[int, int]]],
    clear: Sequence[tuple[int, int, int, int]] = (),
) -> Terrain:
    """Seeded terrain: noise elevation → hills, lakes and a river; forest and fields; roads joining given places.

    Roads are laid last and bridge any water they cross, so every pair of places they join is reachable.
    ``clear`` boxes ``(x0, y0, x1, y1)`` are kept free of water (start zones, target areas).
    """
    n = size
    elevation = value_noise(rng, n)
    field = np.full((n, n), OPEN, dtype=np.int8)
    land = np.ones((n, n), dtype=bool)
    if params.lakes > 0:
        lakes = _quantile_mask(-elevation, params.lakes, land)
        field[lakes] = WATER
        land &= ~lakes
    if params.river:
        # A meandering river across the map, perpendicular to a random axis.
        horizontal = bool(rng.integers(2))
        pos = float(rng.uniform(0.35, 0.65) * n)
        width = 1 + int(n >= 48)
        drift = 0.0
        for i in range(n):
            drift = 0.85 * drift + rng.normal(0, 0.6)
            pos = float(np.clip(pos + drift, 2, n - 3))
            lo, hi = int(pos), int(pos) + width
            if horizontal:
                field[lo:hi, i] = WATER
            else:
                field[i, lo:hi] = WATER
        land = field != WATER
    hills = _quantile_mask(elevation, params.hills, land)
    field[hills] = HILL
    forest_noise = value_noise(rng, n, (6, 12))
    forest = _quantile_mask(forest_noise, params.forest, land & ~hills)
    field[forest] = FOREST
    agri_noise = value_noise(rng, n, (5, 10))
    agri = _quantile_mask(agri_noise, params.agriculture, field == OPEN)
    field[agri] = AGRICULTURE
    for x0, y0, x1, y1 in clear:
        sub = field[y0 : y1 + 1, x0 : x1 + 1]
        sub[sub == WATER] = OPEN
    for a, b in roads:
        _carve_road(field, elevation, a, b)
    for _ in range(params.urban):
        road_cells = np.argwhere(field == ROAD)
        if len(road_cells) == 0:
            break
        cy, cx = road_cells[rng.integers(len(road_cells))]
        block = field[max(0, cy - 1) : cy + 2, max(0, cx - 1) : cx + 2]
        block[(block != ROAD) & (block != WATER)] = URBAN
    # Elevation only matters where it is visible to the player: hills are high, water is low.
    elev = 0.15 + 0.6 * elevation
    elev = np.where(field == HILL, np.maximum(elev, 0.75), elev)
    elev = np.where(field == WATER, 0.05, elev)
    return Terrain(field, elev)
