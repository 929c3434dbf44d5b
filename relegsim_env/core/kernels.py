"""The compiled inner loops of the simulation: shortest paths, reachability, line of sight and detections.

These are the parts whose cost grows with the map (every new move goal needs a distance field over up to 4096
cells, every sensor a view shed) or with the pairs of units (sight and detection between the sides), so they are
compiled with numba; everything else stays plain Python over a few dozen units. Each function is a plain
array-in, array-out routine so it can be read and tested on its own. The results do not depend on what was
computed before (no hidden state), which keeps episodes deterministic.

The movement graph is a fixed-degree neighbour table: ``nbr[c, k]`` is the k-th neighbour of flat cell
``c = y * n + x`` (``-1``: off the map or impassable) and ``w[c, k]`` the cost of that step, the mean of both
cells' entry costs times the step length (1 or sqrt 2).
"""

from __future__ import annotations

import math

import numba
import numpy as np

SQRT2 = math.sqrt(2.0)
EYE_HEIGHT = np.float32(0.02)  # observers and targets stand a little above the ground (elevation is in [0, 1])
# Neighbour order: the four straight steps, then the four diagonals.
_DX = np.array([1, 0, -1, 0, 1, -1, -1, 1], dtype=np.int64)
_DY = np.array([0, 1, 0, -1, 1, 1, -1, -1], dtype=np.int64)


@numba.njit(cache=True)
def movement_table(cost: np.ndarray, diagonal: bool) -> tuple[np.ndarray, np.ndarray]:
    """The neighbour table ``(nbr, w)`` of a square ``cost`` raster (``inf``: impassable), 8- or 4-connected."""
    n = cost.shape[0]
    k_max = 8 if diagonal else 4
    nbr = np.full((n * n, k_max), -1, dtype=np.int32)
    w = np.full((n * n, k_max), np.inf)
    for y in range(n):
        for x in range(n):
            cu = cost[y, x]
            if cu == np.inf:
                continue
            for k in range(k_max):
                nx = x + _DX[k]
                ny = y + _DY[k]
                if nx < 0 or ny < 0 or nx >= n or ny >= n:
                    continue
                cv = cost[ny, nx]
                if cv == np.inf:
                    continue
                nbr[y * n + x, k] = ny * n + nx
                w[y * n + x, k] = 0.5 * (cu + cv) * (SQRT2 if k >= 4 else 1.0)
    return nbr, w


@numba.njit(cache=True)
def shortest_paths(
    nbr: np.ndarray, w: np.ndarray, w_min: float, w_max: float, goal: int, stop: int, extra: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Path costs to ``goal`` and each cell's next step towards it (``-9999``: none), by Dijkstra's algorithm.

    With ``stop < 0`` every cell is settled. Otherwise the search ends once cell ``stop`` is settled and every
    cell whose cost is at most ``dist[stop] + extra`` too; cells left unsettled read ``inf``, and the returned
    bound is the cost up to which the field is exact (``inf`` when complete). Settled cells get exactly the
    values of the complete search, whatever the bound, because the search visits cells in the same order.

    The queue is a bucket queue whose bucket width is just below the cheapest step: no cell can improve another
    of its own bucket, so each bucket is final when it is reached (Dinitz/Dial), and cells within a bucket are
    taken first in, first out, which makes ties deterministic. ``w_min`` / ``w_max``: the cheapest and dearest
    step of the table (:func:`step_range`).
    """
    dist = np.empty(nbr.shape[0])
    pred = np.empty(nbr.shape[0], dtype=np.int32)
    bound = shortest_paths_into(nbr, w, w_min, w_max, goal, stop, extra, dist, pred)
    return dist, pred, bound


@numba.njit(cache=True)
def shortest_paths_into(
    nbr: np.ndarray,
    w: np.ndarray,
    w_min: float,
    w_max: float,
    goal: int,
    stop: int,
    extra: float,
    dist: np.ndarray,
    pred: np.ndarray,
) -> float:
    """:func:`shortest_paths` written into ``dist`` and ``pred`` (one row of the path cache); returns the bound."""
    n_cells, k_max = nbr.shape
    dist[:] = np.inf
    pred[:] = -9999
    done = np.zeros(n_cells, dtype=np.bool_)
    dist[goal] = 0.0
    if w_min == np.inf:  # no step anywhere: only the goal itself
        return np.inf
    inv = 1.0 / (0.999 * w_min)
    n_buckets = 1
    while n_buckets < int(w_max * inv) + 2:  # pending costs span at most one step: a ring of buckets suffices
        n_buckets *= 2
    ring = n_buckets - 1
    head = np.full(n_buckets, -1, dtype=np.int32)
    tail = np.full(n_buckets, -1, dtype=np.int32)
    # Entries of the bucket lists (a cell is entered again each time its cost improves; stale entries are skipped).
    cap = n_cells * (k_max + 1) + 1
    entry_cell = np.empty(cap, dtype=np.int32)
    entry_next = np.empty(cap, dtype=np.int32)
    entry_cell[0] = goal
    entry_next[0] = -1
    head[0] = tail[0] = 0
    used = 1
    pending = 1
    b = 0
    limit = np.inf
    while pending > 0:
        if stop >= 0 and done[stop] and b / inv > limit:
            break
        e = head[b & ring]
        head[b & ring] = tail[b & ring] = -1
        while e >= 0:
            u = entry_cell[e]
            pending -= 1
            du = dist[u]
            if not done[u] and int(du * inv) == b:
                done[u] = True
                if u == stop:
                    limit = du + extra
                for k in range(k_max):
                    v = nbr[u, k]
                    if v < 0 or done[v]:
                        continue
                    nd = du + w[u, k]
                    if nd < dist[v]:
                        dist[v] = nd
                        pred[v] = u
                        s = int(nd * inv) & ring
                        entry_cell[used] = v
                        entry_next[used] = -1
                        if head[s] < 0:
                            head[s] = used
                        else:
                            entry_next[tail[s]] = used
                        tail[s] = used
                        used += 1
                        pending += 1
            e = entry_next[e]  # (a step costs more than a bucket's width: nothing joins the bucket being taken)
        b += 1
    if pending == 0:
        return np.inf
    for c in range(n_cells):
        if not done[c]:
            dist[c] = np.inf
            pred[c] = -9999
    return b / inv


@numba.njit(cache=True)
def path_slot(
    nbr: np.ndarray,
    w: np.ndarray,
    w_range: np.ndarray,
    paths: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    goal: int,
    near: int,
    margin: float,
) -> int:
    """The slot of the path-field cache that holds a field towards ``goal`` exact at least up to the cost of cell
    ``near`` plus ``margin`` (``near < 0``: complete), computing it when missing or too short.

    ``paths = (dist, pred, bound, slot_of_goal, count)``: per slot the field, its next steps and the cost up to
    which it is exact; per cell the slot holding its field (-1: none); the slots in use. A full cache is emptied.
    Fields are exact where they are held whatever was asked before (:func:`shortest_paths`), so what a
    unit reads does not depend on the cache.
    """
    dist, pred, bound, slot_of, count = paths
    s = slot_of[goal]
    if s >= 0:
        b = bound[s]
        if b == np.inf or (near >= 0 and dist[s, near] + margin < b):  # inf + margin < bound is False
            return s
    else:
        if count[0] == dist.shape[0]:
            slot_of[:] = -1
            count[0] = 0
        s = count[0]
        count[0] += 1
        slot_of[goal] = s
    bound[s] = shortest_paths_into(nbr, w, w_range[0], w_range[1], goal, near, margin, dist[s], pred[s])
    return s


@numba.njit(cache=True)
def path_cells(pred: np.ndarray, start: int, goal: int) -> np.ndarray:
    """The cells from ``start`` along the next steps ``pred`` up to ``goal`` (or to where the steps end)."""
    out = np.empty(pred.shape[0], dtype=np.int64)
    k, count = start, 0
    while k >= 0 and count < pred.shape[0]:
        out[count] = k
        count += 1
        if k == goal:
            break
        k = pred[k]
    return out[:count]


@numba.njit(cache=True)
def step_range(nbr: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """The cheapest and the dearest step of a neighbour table (``inf, 0`` when there is none)."""
    w_min = np.inf
    w_max = 0.0
    for c in range(nbr.shape[0]):
        for k in range(nbr.shape[1]):
            if nbr[c, k] >= 0:
                w_min = min(w_min, w[c, k])
                w_max = max(w_max, w[c, k])
    return w_min, w_max


@numba.njit(cache=True)
def flood_fill(nbr: np.ndarray, start: int) -> np.ndarray:
    """Cells connected to ``start`` in the neighbour table (what a ground unit there can reach)."""
    n_cells, k_max = nbr.shape
    seen = np.zeros(n_cells, dtype=np.bool_)
    stack = np.empty(n_cells, dtype=np.int32)
    seen[start] = True
    stack[0] = start
    top = 1
    while top > 0:
        top -= 1
        u = stack[top]
        for k in range(k_max):
            v = nbr[u, k]
            if v >= 0 and not seen[v]:
                seen[v] = True
                stack[top] = v
                top += 1
    return seen


@numba.njit(cache=True)
def _sees(los_block: np.ndarray, elevation: np.ndarray, ax: int, ay: int, h0: float, bx: int, by: int) -> bool:
    """One line from an eye at height ``h0`` over ``(ax, ay)`` to cell ``(bx, by)``, sampled once per cell crossed."""
    n = los_block.shape[0]
    length = max(abs(bx - ax), abs(by - ay))
    if length <= 1:
        return True
    h1 = elevation[by, bx] + EYE_HEIGHT
    block = 0.0
    for j in range(1, length):
        f = j / length
        px = min(max(int(np.rint(ax + (bx - ax) * f)), 0), n - 1)
        py = min(max(int(np.rint(ay + (by - ay) * f)), 0), n - 1)
        block += los_block[py, px]
        if block >= 1.0 or elevation[py, px] > h0 + (h1 - h0) * f + 0.01:
            return False
    return True


@numba.njit(cache=True)
def line_of_sight(los_block: np.ndarray, elevation: np.ndarray, ax: int, ay: int, bx: int, by: int) -> bool:
    """Whether an observer at ``a`` sees cell ``b``: the obstruction summed along the line stays below 1 and no
    cell on it rises above the straight line between both eyes (``EYE_HEIGHT`` above the ground)."""
    return _sees(los_block, elevation, ax, ay, elevation[ay, ax] + EYE_HEIGHT, bx, by)


@numba.njit(cache=True)
def mutual_sight(los_block: np.ndarray, elevation: np.ndarray, ax: int, ay: int, bx: int, by: int) -> bool:
    """:func:`line_of_sight` traced from the lower flat cell of the pair, so it is the same from either end."""
    n = los_block.shape[0]
    if ay * n + ax <= by * n + bx:
        return line_of_sight(los_block, elevation, ax, ay, bx, by)
    return line_of_sight(los_block, elevation, bx, by, ax, ay)


@numba.njit(cache=True)
def view_shed(los_block: np.ndarray, elevation: np.ndarray, x: int, y: int, radius: int) -> np.ndarray:
    """Boolean raster of the cells within ``radius`` (Euclidean) that an observer at ``(x, y)`` sees."""
    n = los_block.shape[0]
    out = np.zeros((n, n), dtype=np.bool_)
    _view_box(out, los_block, elevation, x, y, radius)
    return out


@numba.njit(cache=True)
def _view_box(out: np.ndarray, los_block: np.ndarray, elevation: np.ndarray, x: int, y: int, radius: int) -> None:
    """Write the view shed into ``out`` over the square of side ``2 * radius + 1`` around ``(x, y)`` only."""
    n = los_block.shape[0]
    h0 = elevation[y, x] + EYE_HEIGHT
    for cy in range(max(0, y - radius), min(n, y + radius + 1)):
        for cx in range(max(0, x - radius), min(n, x + radius + 1)):
            inside = (cx - x) ** 2 + (cy - y) ** 2 <= radius * radius
            out[cy, cx] = inside and _sees(los_block, elevation, x, y, h0, cx, cy)


@numba.njit(cache=True)
def add_view(
    visible: np.ndarray,
    views: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    los_block: np.ndarray,
    elevation: np.ndarray,
    x: int,
    y: int,
    radius: int,
) -> None:
    """``visible |= view_shed(x, y, radius)``, from a cache of view sheds.

    ``views = (store, keys, slots, count)``: per slot a raster that is valid around its observer (the square of
    :func:`_view_box`), and an open-addressing table from ``(cell, radius)`` keys to slots (key -1: free), with the
    slots in use in ``count`` (the terrain gives the table 4 keys per slot, so probing ends). A full store is
    emptied. Only the square around the observer is read and or-ed. ``radius`` must be below 256 (sensor ranges
    are up to ~20 cells).
    """
    store, keys, slots, count = views
    n = los_block.shape[0]
    key = (y * n + x) * 256 + radius
    size = keys.shape[0]
    h = (key * 2654435761) % size
    while keys[h] != -1 and keys[h] != key:
        h = (h + 1) % size
    if keys[h] == key:
        s = slots[h]
    else:
        if count[0] == store.shape[0]:
            keys[:] = -1
            count[0] = 0
            h = (key * 2654435761) % size
        s = count[0]
        count[0] += 1
        keys[h], slots[h] = key, s
        _view_box(store[s], los_block, elevation, x, y, radius)
    view = store[s]
    for cy in range(max(0, y - radius), min(n, y + radius + 1)):
        for cx in range(max(0, x - radius), min(n, x + radius + 1)):
            visible[cy, cx] |= view[cy, cx]


@numba.njit(cache=True)
def contacts(
    side_a: np.ndarray, side_b: np.ndarray, los_block: np.ndarray, elevation: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Distances, lines of sight and detections in both directions between the units of two sides.

    Rows of ``side_a`` / ``side_b``: ``(x, y, reach, floor, needed, shrink, exposed)``. Unit ``i`` detects unit
    ``j`` of the other side when it sees it and the distance is at most ``max(reach_i * shrink_j, floor_i if
    exposed_j, 1.5)``: ``reach`` is the observer's sensor range, ``shrink`` what the target's cell and posture
    take off it, ``floor`` the range at which an ``exposed`` target (one that just scanned) is seen regardless.
    Sight is traced only where it matters, up to those ranges or ``needed`` (the weapon range), and reads
    ``False`` beyond; it is :func:`mutual_sight`, as :meth:`relegsim_env.core.terrain.Terrain.line_of_sight` is.

    :return: ``dist`` and ``sees`` ``(A, B)``, ``a_finds`` ``(A, B)`` and ``b_finds`` ``(B, A)``
    """
    na, nb = side_a.shape[0], side_b.shape[0]
    dist = np.empty((na, nb))
    sees = np.zeros((na, nb), dtype=np.bool_)
    a_finds = np.zeros((na, nb), dtype=np.bool_)
    b_finds = np.zeros((nb, na), dtype=np.bool_)
    for i in range(na):
        ax, ay = int(side_a[i, 0]), int(side_a[i, 1])
        for j in range(nb):
            bx, by = int(side_b[j, 0]), int(side_b[j, 1])
            d = math.hypot(ax - bx, ay - by)
            dist[i, j] = d
            ra = side_a[i, 2] * side_b[j, 5]
            if side_b[j, 6] > 0:
                ra = max(ra, side_a[i, 3])
            ra = max(ra, 1.5)
            rb = side_b[j, 2] * side_a[i, 5]
            if side_a[i, 6] > 0:
                rb = max(rb, side_b[j, 3])
            rb = max(rb, 1.5)
            if d > ra and d > rb and d > side_a[i, 4] and d > side_b[j, 4]:
                continue
            s = mutual_sight(los_block, elevation, ax, ay, bx, by)
            sees[i, j] = s
            a_finds[i, j] = s and d <= ra
            b_finds[j, i] = s and d <= rb
    return dist, sees, a_finds, b_finds
