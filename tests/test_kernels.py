"""The compiled grid routines against plain-Python references: shortest paths, bounded fields, reachability, sight."""

from __future__ import annotations

import heapq
import math
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from relegsim_env.core import kernels
from relegsim_env.core.levels import get_level
from relegsim_env.core.scenario import generate_scenario
from relegsim_env.core.terrain import MOVE_COST, PATH_SLOTS, VIEW_SLOTS, Terrain


def reference_dijkstra(cost: np.ndarray, goal: int, diagonal: bool = True) -> np.ndarray:
    """Textbook Dijkstra with a binary heap over the same graph (the mean entry cost times the step length)."""
    n = cost.shape[0]
    steps = [(1, 0), (0, 1), (-1, 0), (0, -1)] + ([(1, 1), (-1, 1), (-1, -1), (1, -1)] if diagonal else [])
    dist = np.full(n * n, np.inf)
    dist[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        ux, uy = u % n, u // n
        for dx, dy in steps:
            x, y = ux + dx, uy + dy
            if 0 <= x < n and 0 <= y < n and math.isfinite(cost[y, x]) and math.isfinite(cost[uy, ux]):
                nd = d + 0.5 * (cost[uy, ux] + cost[y, x]) * math.hypot(dx, dy)
                if nd < dist[y * n + x]:
                    dist[y * n + x] = nd
                    heapq.heappush(heap, (nd, y * n + x))
    return dist


fields = st.integers(0, 2**32 - 1).map(lambda seed: np.random.default_rng(seed).integers(0, 7, size=(16, 16)))


@settings(max_examples=25, deadline=None)
@given(field=fields, goal=st.integers(0, 255), diagonal=st.booleans())
def test_shortest_paths_equal_a_textbook_dijkstra(field: np.ndarray, goal: int, diagonal: bool) -> None:
    cost = MOVE_COST[field]
    nbr, w = kernels.movement_table(cost, diagonal)
    dist, pred, bound = kernels.shortest_paths(nbr, w, *kernels.step_range(nbr, w), goal, -1, 0.0)
    ref = reference_dijkstra(cost, goal, diagonal)
    assert bound == np.inf
    np.testing.assert_allclose(dist, ref, rtol=1e-12)
    # Following the next steps from any reachable cell arrives at the goal, and each step costs what it says.
    n = cost.shape[0]
    for c in np.flatnonzero(np.isfinite(dist) & (np.arange(n * n) != goal)):
        p = int(pred[c])
        step = 0.5 * (cost.flat[c] + cost.flat[p]) * math.hypot(c % n - p % n, c // n - p // n)
        assert dist[c] == pytest.approx(dist[p] + step)
    assert (pred[~np.isfinite(dist)] == -9999).all()


@settings(max_examples=25, deadline=None)
@given(field=fields, goal=st.integers(0, 255), stop=st.integers(0, 255), extra=st.floats(0.0, 5.0))
def test_a_bounded_field_holds_exactly_the_complete_values(field: np.ndarray, goal: int, stop: int, extra: float) -> None:
    cost = MOVE_COST[field]
    nbr, w = kernels.movement_table(cost, True)
    full, full_pred, _ = kernels.shortest_paths(nbr, w, *kernels.step_range(nbr, w), goal, -1, 0.0)
    dist, pred, bound = kernels.shortest_paths(nbr, w, *kernels.step_range(nbr, w), goal, stop, extra)
    held = np.isfinite(dist)
    np.testing.assert_array_equal(dist[held], full[held])
    np.testing.assert_array_equal(pred[held], full_pred[held])
    assert (full[~held] >= bound).all()  # nothing cheaper than the bound is missing
    if np.isfinite(full[stop]):
        assert full[stop] + extra < bound


def test_terrain_paths_do_not_depend_on_what_was_asked_before() -> None:
    sc = generate_scenario(get_level(3), 64, np.random.default_rng(3))
    t = sc.terrain
    goal, far, near = 40 * 64 + 40, 2 * 64 + 3, 38 * 64 + 41
    fresh = Terrain(t.field, t.elevation)
    bounded, _ = t.distances_to(goal, near=near, margin=1.0)
    assert not np.isfinite(bounded[far])  # the field stops short of the far corner ...
    dist, pred = t.distances_to(goal, near=far, margin=1.0)  # ... and is extended when a unit there asks
    full, full_pred = fresh.distances_to(goal)
    assert dist[far] == full[far] and pred[far] == full_pred[far]
    assert dist[near] == bounded[near] == full[near]


def test_the_path_cache_holds_complete_values_through_evictions() -> None:
    sc = generate_scenario(get_level(5), 64, np.random.default_rng(5))
    t = sc.terrain
    fresh = Terrain(t.field, t.elevation)
    rng = np.random.default_rng(0)
    passable = np.flatnonzero(t.passable)
    goals = rng.choice(passable, size=PATH_SLOTS + 20, replace=False)  # more goals than slots: the cache empties
    for k, goal in enumerate(goals):
        near = int(rng.choice(passable))
        s = kernels.path_slot(t._nbr, t._step_cost, t._step_range, t.paths, int(goal), near, 1.0)
        dist, pred = t.paths[0][s], t.paths[1][s]
        full, full_pred = fresh.distances_to(int(goal))
        held = np.isfinite(dist)
        assert held[near] == np.isfinite(full[near]), k
        np.testing.assert_array_equal(dist[held], full[held])
        np.testing.assert_array_equal(pred[held], full_pred[held])
    assert t.paths[4][0] <= PATH_SLOTS


def test_the_view_cache_ors_the_same_view_sheds_through_evictions() -> None:
    sc = generate_scenario(get_level(8), 64, np.random.default_rng(8))
    t = sc.terrain
    rng = np.random.default_rng(1)
    for _ in range(VIEW_SLOTS // 2 + 10):  # two observers per round: the store fills and is emptied
        visible = np.zeros((64, 64), dtype=bool)
        expected = np.zeros((64, 64), dtype=bool)
        for x, y, r in zip(rng.integers(0, 64, 2), rng.integers(0, 64, 2), rng.choice([8, 12, 13, 19], 2), strict=True):
            kernels.add_view(visible, t.views, t.los_block, t.elevation, int(x), int(y), int(r))
            expected |= kernels.view_shed(t.los_block, t.elevation, int(x), int(y), int(r))
        np.testing.assert_array_equal(visible, expected)
    x, y = 30, 30  # a cached observer again: the same raster
    visible = np.zeros((64, 64), dtype=bool)
    for _ in range(2):
        kernels.add_view(visible, t.views, t.los_block, t.elevation, x, y, 12)
    np.testing.assert_array_equal(visible, kernels.view_shed(t.los_block, t.elevation, x, y, 12))


@settings(max_examples=25, deadline=None)
@given(field=fields, start=st.integers(0, 255))
def test_flood_fill_is_breadth_first_reachability(field: np.ndarray, start: int) -> None:
    passable = np.isfinite(MOVE_COST[field])
    nbr, _ = kernels.movement_table(MOVE_COST[field], True)
    seen = np.zeros(256, dtype=bool)
    seen[start] = True
    queue = deque([start])
    while queue:
        u = queue.popleft()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                x, y = u % 16 + dx, u // 16 + dy
                if 0 <= x < 16 and 0 <= y < 16 and passable[y, x] and passable.flat[u] and not seen[y * 16 + x]:
                    seen[y * 16 + x] = True
                    queue.append(y * 16 + x)
    np.testing.assert_array_equal(kernels.flood_fill(nbr, start), seen)


def test_sight_is_blocked_by_forest_and_hills_and_the_view_matches_single_lines() -> None:
    n = 32
    los_block = np.zeros((n, n), dtype=np.float32)
    elevation = np.full((n, n), 0.3, dtype=np.float32)
    los_block[10, 12:15] = 0.34  # three forest cells: 1.02 >= 1, blocked
    elevation[20, 15] = 0.9  # a hill
    assert kernels.line_of_sight(los_block, elevation, 10, 10, 20, 10) is False
    assert kernels.line_of_sight(los_block, elevation, 10, 11, 20, 11) is True
    assert kernels.line_of_sight(los_block, elevation, 10, 20, 20, 20) is False
    assert kernels.line_of_sight(elevation * 0, elevation, 14, 20, 15, 20) is True  # adjacent cells always
    view = kernels.view_shed(los_block, elevation, 10, 10, 9)
    for y in range(n):
        for x in range(n):
            inside = (x - 10) ** 2 + (y - 10) ** 2 <= 81
            assert view[y, x] == (inside and kernels.line_of_sight(los_block, elevation, 10, 10, x, y))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_contacts_follow_the_detection_rule_in_both_directions(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 32
    los_block = rng.choice(np.array([0.0, 0.05, 0.34], dtype=np.float32), size=(n, n))
    elevation = rng.uniform(0.1, 0.5, size=(n, n)).astype(np.float32)

    def table(k: int) -> np.ndarray:
        xy = rng.integers(0, n, size=(k, 2))
        return np.column_stack(
            [xy, rng.uniform(2, 12, k), rng.uniform(10, 20, k), rng.uniform(2, 6, k), rng.uniform(0.2, 1, k),
             rng.integers(0, 2, k)]
        ).astype(np.float64)  # fmt: skip

    a, b = table(4), table(5)
    dist, sees, a_finds, b_finds = kernels.contacts(a, b, los_block, elevation)
    for i in range(4):
        for j in range(5):
            (ax, ay), (bx, by) = a[i, :2].astype(int), b[j, :2].astype(int)
            d = math.hypot(ax - bx, ay - by)
            assert dist[i, j] == pytest.approx(d)
            ra = max(a[i, 2] * b[j, 5], a[i, 3] if b[j, 6] else 0.0, 1.5)
            rb = max(b[j, 2] * a[i, 5], b[j, 3] if a[i, 6] else 0.0, 1.5)
            if d <= max(ra, rb, a[i, 4], b[j, 4]):  # sight is traced where some range needs it
                first = (ax, ay, bx, by) if ay * n + ax <= by * n + bx else (bx, by, ax, ay)
                assert sees[i, j] == kernels.line_of_sight(los_block, elevation, *first)
            else:
                assert not sees[i, j]
            assert a_finds[i, j] == (sees[i, j] and d <= ra)
            assert b_finds[j, i] == (sees[i, j] and d <= rb)
