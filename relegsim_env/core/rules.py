"""The rules of one simulation step, compiled: orders' goals, movement, the defender, detection, fire, resupply.

:class:`relegsim_env.core.sim.Simulation` keeps every unit of both sides as one row of its tables (struct of
arrays), and each phase of a step is one function here that runs over all rows at once, so a step costs a few
compiled calls instead of Python work per unit and pair. Rows: the own units first (row ``i`` is ``own_entity
i``), then the enemies (row ``n_own + j`` is ``enemy_entity j``).

- ``ints`` (int64), columns :data:`X` ... :data:`INDEX`: cell, home cell, side, alive / arrived flags, posture,
  order and its arguments (a move's target cell, or an attack's target index on the other side), the waypoint of
  a flanking attack (``-1``: none), the step of the last hit taken and the step until which a scan exposes it.
- ``floats`` (float64), columns :data:`STRENGTH`, :data:`AMMO`, :data:`MOVE_POINTS`.
- ``kinds`` (float64), the unit kind's constants per row: :data:`SPEED` ... :data:`FULL_AMMO`.
- ``tally`` (float64, 2): damage dealt to the defender and taken by the attacker, summed in hit order.

Every function reads and writes only its arguments, in a fixed row order, so episodes stay deterministic; each
docstring states its rule in words.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from relegsim_env.core.kernels import add_view, mutual_sight, path_slot
from relegsim_env.core.kernels import contacts as pair_contacts

OWN, ENEMY = 0, 1
# Postures
NORMAL, HIDDEN, OBSERVING = 0, 1, 2
# Order kinds (also the order code in the observation vector)
ORDER_KINDS = ("hold", "move", "attack", "observe", "hide", "recharge")
HOLD, MOVE, ATTACK, OBSERVE, HIDE, RECHARGE = range(len(ORDER_KINDS))
# Defender styles (Level.defender)
DEFENDER_STYLES = ("hold", "reposition", "counterattack")
HOLD_STYLE, REPOSITION, COUNTERATTACK = range(len(DEFENDER_STYLES))

DUG_IN_COVER = 0.6  # a holding defender inside the area is entrenched ...
CROSSFIRE_ANGLE = math.radians(90)  # ... until it is engaged from two sides at least this far apart
CROSSFIRE_BONUS = 1.6
HIDE_DETECTION = 0.4  # a hidden unit is detected only within this share of the sensor range
OBSERVE_SENSOR = 1.5
RETURN_FIRE_RATE = 0.5
SCAN_RANGE = 2.0
SCAN_COST = 5.0  # ammunition (battery) spent per scan
EXPOSED_STEPS = 3  # a scanning unit is visible to the defender for this long
LAST_KNOWN_DECAY = 30  # steps until a last-known enemy position fades from the picture
RECHARGE_QUIET_STEPS = 3  # steps without taking fire before recharging works
SIDESTEP_SLACK = 1.0  # path cost a blocked unit accepts to step around a unit in its way
COUNTERATTACK_RANGE = 12.0  # a counter-attacking defender strikes only attackers this close ...
COUNTERATTACK_RATIO = 0.7  # ... and weaker than this share of its own strength

# Columns of the ``ints`` table
X, Y, HOME_X, HOME_Y, SIDE, ALIVE, ARRIVED, POSTURE, ORDER, ARG0, ARG1, WP_X, WP_Y, LAST_HIT, EXPOSED, INDEX = range(16)
INT_COLUMNS = 16
# Columns of the ``floats`` table
STRENGTH, AMMO, MOVE_POINTS = range(3)
FLOAT_COLUMNS = 3
# Columns of the ``kinds`` table
SPEED, WEAPON, SENSOR, FIREPOWER, FULL_STRENGTH, FULL_AMMO = range(6)
KIND_COLUMNS = 6


@numba.njit(cache=True)
def in_box(box: np.ndarray, x: int, y: int) -> bool:
    """Whether cell ``(x, y)`` lies in the rectangle ``box = (x0, y0, x1, y1)`` (inclusive)."""
    return box[0] <= x <= box[2] and box[1] <= y <= box[3]


@numba.njit(cache=True)
def hit(ints: np.ndarray, floats: np.ndarray, g: int, dmg: float, t: int, detected: np.ndarray, tally: np.ndarray) -> None:
    """Row ``g`` takes ``dmg`` (at most what it has left); at zero it is destroyed and, if an enemy, forgotten."""
    if ints[g, ALIVE] == 0 or dmg <= 0:
        return
    dmg = min(dmg, floats[g, STRENGTH])
    floats[g, STRENGTH] -= dmg
    ints[g, LAST_HIT] = t
    if ints[g, SIDE] == OWN:
        tally[1] += dmg
    else:
        tally[0] += dmg
    if floats[g, STRENGTH] <= 1e-6:
        floats[g, STRENGTH] = 0.0
        ints[g, ALIVE] = 0
        if ints[g, SIDE] == ENEMY:
            detected[ints[g, INDEX]] = False


@numba.njit(cache=True)
def unit_rows(ints: np.ndarray, kinds: np.ndarray, rows: np.ndarray, concealment: np.ndarray, t: int) -> np.ndarray:
    """The sensing table of :func:`relegsim_env.core.kernels.contacts` for ``rows``: ``(x, y, reach, floor, weapon
    range, shrink, exposed)``. ``reach`` is the sensor range (x ``OBSERVE_SENSOR`` while observing), ``floor`` the
    range at which a target that just scanned is seen anyway, ``shrink`` what the unit's cell and posture take off
    an observer's range (concealment, ``HIDE_DETECTION`` while hidden), ``exposed`` 1 for an own unit that scanned in
    the last ``EXPOSED_STEPS`` steps."""
    out = np.empty((rows.shape[0], 7))
    for k in range(rows.shape[0]):
        g = rows[k]
        x, y = ints[g, X], ints[g, Y]
        out[k, 0] = x
        out[k, 1] = y
        out[k, 2] = kinds[g, SENSOR] * (OBSERVE_SENSOR if ints[g, POSTURE] == OBSERVING else 1.0)
        out[k, 3] = kinds[g, SENSOR] * SCAN_RANGE
        out[k, 4] = kinds[g, WEAPON]
        out[k, 5] = (1.0 - np.float64(concealment[y, x])) * (HIDE_DETECTION if ints[g, POSTURE] == HIDDEN else 1.0)
        out[k, 6] = 1.0 if ints[g, SIDE] == OWN and t <= ints[g, EXPOSED] else 0.0
    return out


@numba.njit(cache=True)
def contacts_between(
    ints: np.ndarray,
    kinds: np.ndarray,
    rows_a: np.ndarray,
    rows_b: np.ndarray,
    sight: tuple[np.ndarray, np.ndarray, np.ndarray],
    t: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Distances, sight and detections between the units ``rows_a`` and ``rows_b`` (:func:`kernels.contacts` on
    :func:`unit_rows`): ``dist``, ``sees`` and ``a_finds`` ``(A, B)``, ``b_finds`` ``(B, A)``.
    ``sight = (concealment, los_block, elevation)``."""
    concealment, los_block, elevation = sight
    na, nb = rows_a.shape[0], rows_b.shape[0]
    if na == 0 or nb == 0:
        none = np.zeros((na, nb), dtype=np.bool_)
        return np.zeros((na, nb)), none, none.copy(), np.zeros((nb, na), dtype=np.bool_)
    a = unit_rows(ints, kinds, rows_a, concealment, t)
    b = unit_rows(ints, kinds, rows_b, concealment, t)
    return pair_contacts(a, b, los_block, elevation)


@numba.njit(cache=True)
def contacts_of(
    ints: np.ndarray, kinds: np.ndarray, n_own: int, sight: tuple[np.ndarray, np.ndarray, np.ndarray], t: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`contacts_between` all own units and all enemies: ``dist``, ``sees`` and ``own_finds`` ``(own,
    enemy)``, ``enemy_finds`` ``(enemy, own)``."""
    return contacts_between(ints, kinds, np.arange(n_own), np.arange(n_own, ints.shape[0]), sight, t)


@numba.njit(cache=True)
def known_cell(ints: np.ndarray, n_own: int, j: int, detected: np.ndarray, last_known: np.ndarray) -> tuple[int, int]:
    """Where the attacker believes enemy ``j`` is: its true cell while detected, else its last-known one."""
    if detected[j]:
        return ints[n_own + j, X], ints[n_own + j, Y]
    return last_known[j, 0], last_known[j, 1]


@numba.njit(cache=True)
def in_contact(ints: np.ndarray, kinds: np.ndarray, n_own: int, i: int, detected: np.ndarray, t: int) -> bool:
    """Whether own unit ``i`` was hit in the last ``RECHARGE_QUIET_STEPS`` steps or a detected enemy is within its
    sensor range (then it cannot recharge)."""
    if t - ints[i, LAST_HIT] < RECHARGE_QUIET_STEPS:
        return True
    for g in range(n_own, ints.shape[0]):
        if ints[g, ALIVE] != 0 and detected[g - n_own]:
            if math.hypot(ints[i, X] - ints[g, X], ints[i, Y] - ints[g, Y]) <= kinds[i, SENSOR]:
                return True
    return False


# ---------------------------------------------------------------------------------------------- movement
@numba.njit(cache=True)
def goal_of(
    ints: np.ndarray,
    kinds: np.ndarray,
    g: int,
    n_own: int,
    detected: np.ndarray,
    last_known: np.ndarray,
    los_block: np.ndarray,
    elevation: np.ndarray,
) -> tuple[int, int]:
    """The cell row ``g`` walks towards this step, ``(-1, -1)`` for none; ends orders that are done.

    A move heads for its target and turns into hold there. An attack on a destroyed unit turns into hold; a
    flanking attack first walks to its waypoint (until within 2 cells), then to the target (for the attacker: where
    it believes the target is) and stands to fire once within 80 % of its weapon range with the target in sight.
    """
    order = ints[g, ORDER]
    x, y = ints[g, X], ints[g, Y]
    if order == MOVE:
        if x == ints[g, ARG0] and y == ints[g, ARG1]:
            ints[g, ORDER] = HOLD
            return -1, -1
        return ints[g, ARG0], ints[g, ARG1]
    if order != ATTACK:
        return -1, -1
    own_side = ints[g, SIDE] == OWN
    target = n_own + ints[g, ARG0] if own_side else ints[g, ARG0]
    if ints[target, ALIVE] == 0:
        ints[g, ORDER] = HOLD
        ints[g, ARG0], ints[g, ARG1] = x, y
        ints[g, WP_X] = ints[g, WP_Y] = -1
        return -1, -1
    if ints[g, WP_X] >= 0:
        if math.hypot(ints[g, WP_X] - x, ints[g, WP_Y] - y) <= 2.0:
            ints[g, WP_X] = ints[g, WP_Y] = -1
        else:
            return ints[g, WP_X], ints[g, WP_Y]
    if own_side:
        tx, ty = known_cell(ints, n_own, ints[g, ARG0], detected, last_known)
    else:
        tx, ty = ints[target, X], ints[target, Y]
    if math.hypot(tx - x, ty - y) <= 0.8 * kinds[g, WEAPON] and mutual_sight(
        los_block, elevation, x, y, ints[target, X], ints[target, Y]
    ):
        return -1, -1  # in range: stand and fire
    return tx, ty


@numba.njit(cache=True)
def move(
    ints: np.ndarray,
    floats: np.ndarray,
    kinds: np.ndarray,
    n_own: int,
    detected: np.ndarray,
    last_known: np.ndarray,
    known_mines: np.ndarray,
    mines: np.ndarray,
    terrain: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    paths: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    mine_damage: float,
    t: int,
    tally: np.ndarray,
) -> None:
    """Every living unit, own ones first, walks the cheapest path towards its goal (:func:`goal_of`).

    A unit gains its speed in movement points per step (saving at most ``2 * speed + 2``) and spends a cell's
    ``move_cost`` (x1.41 diagonally) to enter it, up to 4 cells a step. A cell taken by another unit is avoided by
    stepping to the free neighbour nearest the goal if its path cost is less than ``SIDESTEP_SLACK`` above the
    unit's own; otherwise the unit waits. Entering a cell mined by the other side costs ``2 * mine_damage`` and ends the move
    (an own unit then knows that mine). ``terrain = (los_block, elevation, move_cost, nbr, w, w_range)``.
    """
    los_block, elevation, move_cost = terrain[0], terrain[1], terrain[2]
    n = move_cost.shape[0]
    occupied = np.zeros((n, n), dtype=np.bool_)
    for g in range(ints.shape[0]):
        if ints[g, ALIVE] != 0:
            occupied[ints[g, Y], ints[g, X]] = True
    for g in range(ints.shape[0]):
        if ints[g, ALIVE] == 0:
            continue
        gx, gy = goal_of(ints, kinds, g, n_own, detected, last_known, los_block, elevation)
        if gx < 0 or (gx == ints[g, X] and gy == ints[g, Y]):
            floats[g, MOVE_POINTS] = 0.0
            continue
        speed = kinds[g, SPEED]
        floats[g, MOVE_POINTS] = min(floats[g, MOVE_POINTS] + speed, 2.0 * speed + 2.0)
        _walk(ints, floats, g, gx, gy, occupied, detected, known_mines, mines, terrain, paths, mine_damage, t, tally)


@numba.njit(cache=True)
def _walk(
    ints: np.ndarray,
    floats: np.ndarray,
    g: int,
    gx: int,
    gy: int,
    occupied: np.ndarray,
    detected: np.ndarray,
    known_mines: np.ndarray,
    mines: np.ndarray,
    terrain: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    paths: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    mine_damage: float,
    t: int,
    tally: np.ndarray,
) -> None:
    """Row ``g``'s walk of this step towards ``(gx, gy)``, cell by cell while its movement points last (see :func:`move`)."""
    _, _, move_cost, nbr, w, w_range = terrain
    n = move_cost.shape[0]
    goal = gy * n + gx
    own_code = 1 if ints[g, SIDE] == OWN else 2
    for _ in range(4):
        x, y = ints[g, X], ints[g, Y]
        here = y * n + x
        # The field only has to reach as far as this unit (and the neighbours it may sidestep to).
        s = path_slot(nbr, w, w_range, paths, goal, here, SIDESTEP_SLACK)
        dist, pred = paths[0][s], paths[1][s]
        nxt = pred[here]
        if nxt < 0 or not math.isfinite(dist[here]):
            return
        nx, ny = nxt % n, nxt // n
        if occupied[ny, nx]:
            nx, ny = _sidestep(dist, occupied, x, y)
            if nx < 0:
                return
        cost = move_cost[ny, nx] * (1.41 if nx != x and ny != y else 1.0)
        if floats[g, MOVE_POINTS] < cost:
            return
        occupied[y, x] = False
        occupied[ny, nx] = True
        ints[g, X], ints[g, Y] = nx, ny
        floats[g, MOVE_POINTS] -= cost
        if mines[ny, nx] != 0 and mines[ny, nx] != own_code:
            hit(ints, floats, g, 2 * mine_damage, t, detected, tally)
            if own_code == 1:
                known_mines[ny, nx] = True
            return  # a mine stops the move for this step
        if nx == gx and ny == gy:
            return


@numba.njit(cache=True)
def _sidestep(dist: np.ndarray, occupied: np.ndarray, x: int, y: int) -> tuple[int, int]:
    """The free neighbour of ``(x, y)`` closest to the goal, if it costs less than ``SIDESTEP_SLACK`` more than
    ``(x, y)`` itself (units flow around each other); ``(-1, -1)`` for none."""
    n = occupied.shape[0]
    bx, by, best = -1, -1, dist[y * n + x] + SIDESTEP_SLACK
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            cx, cy = x + dx, y + dy
            if (dx != 0 or dy != 0) and 0 <= cx < n and 0 <= cy < n and not occupied[cy, cx]:
                if dist[cy * n + cx] < best:
                    bx, by, best = cx, cy, dist[cy * n + cx]
    return bx, by


# ---------------------------------------------------------------------------------------------- the defender
@numba.njit(cache=True)
def cover_towards(
    ints: np.ndarray, g: int, threat: int, n_own: int, box: np.ndarray, cover: np.ndarray, passable: np.ndarray
) -> tuple[int, int]:
    """The best-covered free cell of the target area for defender row ``g`` that still faces row ``threat``:
    the highest ``cover - 0.05 * distance to the threat - 0.02 * distance from here`` (first in row order on ties);
    its own cell when none is free."""
    ex, ey = ints[g, X], ints[g, Y]
    tx, ty = ints[threat, X], ints[threat, Y]
    bx, by, best = ex, ey, -np.inf
    for y in range(box[1], box[3] + 1):
        for x in range(box[0], box[2] + 1):
            if not passable[y, x]:
                continue
            taken = False
            for o in range(n_own, ints.shape[0]):
                if o != g and ints[o, ALIVE] != 0 and ints[o, X] == x and ints[o, Y] == y:
                    taken = True
            if taken:
                continue
            score = np.float64(cover[y, x]) - 0.05 * math.hypot(x - tx, y - ty)
            score -= 0.02 * math.hypot(x - ex, y - ey)
            if score > best:
                bx, by, best = x, y, score
    return bx, by


@numba.njit(cache=True)
def defender_orders(
    ints: np.ndarray,
    floats: np.ndarray,
    kinds: np.ndarray,
    n_own: int,
    style: int,
    t: int,
    box: np.ndarray,
    sight: tuple[np.ndarray, np.ndarray, np.ndarray],
    cover: np.ndarray,
    passable: np.ndarray,
) -> None:
    """The scripted defence, per living defender that is not still on its way somewhere.

    Who the defenders detect (:func:`contacts_of`, before anyone moves) is computed only once a defender's style
    or order needs it, since the hold style rarely does. In order: a counter-attacking defender that sees an
    attacker weaker than ``COUNTERATTACK_RATIO`` of its own strength within ``COUNTERATTACK_RANGE`` attacks the
    weakest it sees; an attacking defender outside the area that sees no one falls back to its home cell; a
    repositioning or counter-attacking one that sees attackers moves, every 10th
    step, to cover facing the nearest (:func:`cover_towards`); one that reached its cell holds.
    """
    found = np.zeros((0, 0), dtype=np.bool_)
    for g in range(n_own, ints.shape[0]):
        if ints[g, ALIVE] == 0:
            continue
        j = g - n_own
        ex, ey = ints[g, X], ints[g, Y]
        order = ints[g, ORDER]
        if order == MOVE and (ex != ints[g, ARG0] or ey != ints[g, ARG1]):
            continue  # finish the current move (reinforcements, repositioning)
        seen, weak, threat = False, -1, -1
        if style != HOLD_STYLE or order == ATTACK:
            if found.shape[0] == 0:
                found = contacts_of(ints, kinds, n_own, sight, t)[3]
            weak_strength, threat_d = np.inf, np.inf
            for i in range(n_own):
                if ints[i, ALIVE] != 0 and found[j, i]:
                    seen = True
                    if floats[i, STRENGTH] < weak_strength:
                        weak, weak_strength = i, floats[i, STRENGTH]
                    d = math.hypot(ex - ints[i, X], ey - ints[i, Y])
                    if d < threat_d:
                        threat, threat_d = i, d
        if style == COUNTERATTACK and seen:
            if floats[weak, STRENGTH] < COUNTERATTACK_RATIO * floats[g, STRENGTH] and (
                math.hypot(ex - ints[weak, X], ey - ints[weak, Y]) <= COUNTERATTACK_RANGE
            ):
                ints[g, ORDER], ints[g, ARG0], ints[g, ARG1] = ATTACK, weak, 0
                continue
        if order == ATTACK and not in_box(box, ex, ey) and not seen:
            ints[g, ORDER], ints[g, ARG0], ints[g, ARG1] = MOVE, ints[g, HOME_X], ints[g, HOME_Y]
            continue  # lost contact: fall back to the area
        if style != HOLD_STYLE and seen and t % 10 == 0:
            cx, cy = cover_towards(ints, g, threat, n_own, box, cover, passable)
            ints[g, ORDER], ints[g, ARG0], ints[g, ARG1] = MOVE, cx, cy
            continue
        if order != ATTACK and ex == ints[g, ARG0] and ey == ints[g, ARG1]:
            ints[g, ORDER] = HOLD


# ---------------------------------------------------------------------------------------------- sensing
@numba.njit(cache=True)
def detect(
    ints: np.ndarray,
    n_own: int,
    a_finds: np.ndarray,
    fog: bool,
    reveals: np.ndarray,
    detected: np.ndarray,
    last_known: np.ndarray,
    last_seen: np.ndarray,
    t: int,
) -> None:
    """The attacker's picture of the enemies: without fog every living enemy is detected; with fog one is detected
    when a living own unit detects it (``a_finds[i, j]``, see :func:`kernels.contacts`) or it stands in a revealed
    circle (rows ``(x, y, radius)`` of ``reveals``: scans, helicopters, air support). Detection updates the
    last-known cell and step."""
    for j in range(ints.shape[0] - n_own):
        g = n_own + j
        alive = ints[g, ALIVE] != 0
        seen = alive
        if fog and alive:
            seen = False
            for i in range(n_own):
                if ints[i, ALIVE] != 0 and a_finds[i, j]:
                    seen = True
                    break
            for r in range(reveals.shape[0]):
                if not seen and math.hypot(ints[g, X] - reveals[r, 0], ints[g, Y] - reveals[r, 1]) <= reveals[r, 2]:
                    seen = True
        detected[j] = seen
        if seen:
            last_known[j, 0], last_known[j, 1] = ints[g, X], ints[g, Y]
            last_seen[j] = t


@numba.njit(cache=True)
def resolve(
    ints: np.ndarray,
    floats: np.ndarray,
    kinds: np.ndarray,
    n_own: int,
    picture: tuple[np.ndarray, np.ndarray, np.ndarray],
    reveals: np.ndarray,
    fog: bool,
    t: int,
    box: np.ndarray,
    terrain: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    tally: np.ndarray,
) -> None:
    """The phases after movement, in order: who sees and detects whom (:func:`contacts_of`), the attacker's picture
    (:func:`detect`), fire (:func:`fire`), resupply (:func:`recharge`).

    ``picture = (detected, last_known, last_seen)``, ``terrain = (concealment, los_block, elevation, cover)``.
    """
    detected, last_known, last_seen = picture
    concealment, los_block, elevation, cover = terrain
    contacts = contacts_of(ints, kinds, n_own, (concealment, los_block, elevation), t)
    detect(ints, n_own, contacts[2], fog, reveals, detected, last_known, last_seen, t)
    fire(ints, floats, kinds, n_own, contacts, detected, last_known, last_seen, fog, t, box, cover, elevation, tally)
    recharge(ints, floats, kinds, n_own, detected, t)


@numba.njit(cache=True)
def visible_cells(
    ints: np.ndarray,
    kinds: np.ndarray,
    n_own: int,
    views: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    los_block: np.ndarray,
    elevation: np.ndarray,
) -> np.ndarray:
    """The cells the living own units see: the union of their view sheds over their sensor ranges (x
    ``OBSERVE_SENSOR`` while observing, rounded down), from the terrain's cache (:func:`kernels.add_view`)."""
    n = los_block.shape[0]
    visible = np.zeros((n, n), dtype=np.bool_)
    for i in range(n_own):
        if ints[i, ALIVE] != 0:
            radius = int(kinds[i, SENSOR] * (OBSERVE_SENSOR if ints[i, POSTURE] == OBSERVING else 1.0))
            add_view(visible, views, los_block, elevation, ints[i, X], ints[i, Y], radius)
    return visible


# ---------------------------------------------------------------------------------------------- fire
@numba.njit(cache=True)
def _nearest(ints: np.ndarray, dist_row: np.ndarray, allowed: np.ndarray, offset: int, reach: float) -> int:
    """The row (``offset + k``) of the nearest living unit ``k`` with ``allowed[k]`` within ``reach`` (first on
    ties), -1 for none."""
    best, best_d = -1, np.inf
    for k in range(dist_row.shape[0]):
        d = dist_row[k]
        if allowed[k] and ints[offset + k, ALIVE] != 0 and d <= reach and d < best_d:
            best, best_d = offset + k, d
    return best


@numba.njit(cache=True)
def fire(
    ints: np.ndarray,
    floats: np.ndarray,
    kinds: np.ndarray,
    n_own: int,
    contacts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    detected: np.ndarray,
    last_known: np.ndarray,
    last_seen: np.ndarray,
    fog: bool,
    t: int,
    box: np.ndarray,
    cover: np.ndarray,
    elevation: np.ndarray,
    tally: np.ndarray,
) -> None:
    """Everyone with a target in range and sight fires; damage is applied simultaneously, after all shots.

    Targets: an own unit (not hidden) under an attack order fires at its target at full rate when it is in range,
    detected and in sight, else it returns fire at ``RETURN_FIRE_RATE`` on the nearest detected enemy in range and
    sight; a defender fires at the nearest attacker it detects in range. Damage: ``firepower * sqrt(strength share)
    * rate`` (x0.1 without ammunition, which each shot spends by its rate), falling off to half at the weapon's
    range, x(0.6..1.4) for the height difference, reduced by the target cell's cover (+``DUG_IN_COVER`` for a
    holding defender in the area, +0.2 while hidden, at most 0.85). A defender engaged from two bearings at least
    ``CROSSFIRE_ANGLE`` apart loses its entrenchment and takes ``CROSSFIRE_BONUS`` x the damage. A defender that
    fired is detected by the unit it fired at if that one is within its own sensor range (muzzle flash).
    """
    shooter, target, rate = _shots(ints, kinds, n_own, contacts, detected)
    flanked = _flanked(ints, n_own, shooter, target)
    damage = np.empty(shooter.shape[0])
    for k in range(shooter.shape[0]):
        s, tg = shooter[k], target[k]
        sx, sy, tx, ty = ints[s, X], ints[s, Y], ints[tg, X], ints[tg, Y]
        d = math.hypot(sx - tx, sy - ty)
        power = kinds[s, FIREPOWER] * math.sqrt(max(floats[s, STRENGTH], 0.0) / kinds[s, FULL_STRENGTH]) * rate[k]
        power *= 1.0 if floats[s, AMMO] > 0 else 0.1
        floats[s, AMMO] = max(0.0, floats[s, AMMO] - rate[k])
        falloff = 1.0 - 0.5 * d / kinds[s, WEAPON]
        elev = min(1.4, max(0.6, 1.0 + 1.5 * np.float64(elevation[sy, sx] - elevation[ty, tx])))
        cover_here = np.float64(cover[ty, tx])
        enemy_target = ints[tg, SIDE] == ENEMY
        if enemy_target and ints[tg, ORDER] == HOLD and in_box(box, tx, ty) and not flanked[tg - n_own]:
            cover_here += DUG_IN_COVER
        if ints[tg, POSTURE] == HIDDEN:
            cover_here += 0.2
        dmg = power * falloff * elev * (1.0 - min(cover_here, 0.85))
        if enemy_target and flanked[tg - n_own]:
            dmg *= CROSSFIRE_BONUS
        damage[k] = dmg
    for k in range(shooter.shape[0]):
        hit(ints, floats, target[k], damage[k], t, detected, tally)
    for k in range(shooter.shape[0]):  # a defender that fired gives its position away to the unit it fired at
        s, tg = shooter[k], target[k]
        if ints[s, SIDE] == ENEMY and ints[s, ALIVE] != 0 and fog:
            if math.hypot(ints[s, X] - ints[tg, X], ints[s, Y] - ints[tg, Y]) <= kinds[tg, SENSOR]:
                j = s - n_own
                detected[j] = True
                last_known[j, 0], last_known[j, 1] = ints[s, X], ints[s, Y]
                last_seen[j] = t


@numba.njit(cache=True)
def _shots(
    ints: np.ndarray,
    kinds: np.ndarray,
    n_own: int,
    contacts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    detected: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Who fires at whom this step and at what rate (see :func:`fire`): ``(shooter rows, target rows, rates)``,
    own units first."""
    dist, sees, _, enemy_finds = contacts
    n_enemy = ints.shape[0] - n_own
    shooter = np.empty(ints.shape[0], dtype=np.int64)
    target = np.empty(ints.shape[0], dtype=np.int64)
    rate = np.empty(ints.shape[0])
    n_shots = 0
    allowed = np.empty(n_enemy, dtype=np.bool_)
    for i in range(n_own):
        if ints[i, ALIVE] == 0 or ints[i, POSTURE] == HIDDEN:
            continue
        tgt, r = -1, RETURN_FIRE_RATE
        if ints[i, ORDER] == ATTACK:
            j = ints[i, ARG0]
            if ints[n_own + j, ALIVE] != 0 and dist[i, j] <= kinds[i, WEAPON] and detected[j] and sees[i, j]:
                tgt, r = n_own + j, 1.0
        if tgt < 0:  # return fire at the nearest detected enemy in sight
            for j in range(n_enemy):
                allowed[j] = detected[j] and sees[i, j]
            tgt = _nearest(ints, dist[i], allowed, n_own, kinds[i, WEAPON])
        if tgt >= 0:
            shooter[n_shots], target[n_shots], rate[n_shots] = i, tgt, r
            n_shots += 1
    for j in range(n_enemy):
        g = n_own + j
        if ints[g, ALIVE] != 0:
            tgt = _nearest(ints, dist[:, j], enemy_finds[j], 0, kinds[g, WEAPON])
            if tgt >= 0:
                shooter[n_shots], target[n_shots], rate[n_shots] = g, tgt, 1.0
                n_shots += 1
    return shooter[:n_shots], target[:n_shots], rate[:n_shots]


@numba.njit(cache=True)
def _flanked(ints: np.ndarray, n_own: int, shooter: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per defender: whether two own units fire at it from bearings at least ``CROSSFIRE_ANGLE`` apart."""
    flanked = np.zeros(ints.shape[0] - n_own, dtype=np.bool_)
    for a in range(shooter.shape[0]):
        if ints[shooter[a], SIDE] != OWN:
            continue
        tx, ty = ints[target[a], X], ints[target[a], Y]
        for b in range(a + 1, shooter.shape[0]):
            if ints[shooter[b], SIDE] != OWN or target[b] != target[a]:
                continue
            ba = math.atan2(ints[shooter[a], Y] - ty, ints[shooter[a], X] - tx)
            bb = math.atan2(ints[shooter[b], Y] - ty, ints[shooter[b], X] - tx)
            d = abs(ba - bb) % (2 * math.pi)
            if min(d, 2 * math.pi - d) >= CROSSFIRE_ANGLE:
                flanked[target[a] - n_own] = True
    return flanked


@numba.njit(cache=True)
def recharge(ints: np.ndarray, floats: np.ndarray, kinds: np.ndarray, n_own: int, detected: np.ndarray, t: int) -> None:
    """Own units under a recharge order that are out of contact (:func:`in_contact`) regain 10 % of their ammunition
    and 2 % of their strength per step, and hold once both are full."""
    for i in range(n_own):
        if ints[i, ALIVE] == 0 or ints[i, ORDER] != RECHARGE or in_contact(ints, kinds, n_own, i, detected, t):
            continue
        floats[i, AMMO] = min(kinds[i, FULL_AMMO], floats[i, AMMO] + 0.1 * kinds[i, FULL_AMMO])
        floats[i, STRENGTH] = min(kinds[i, FULL_STRENGTH], floats[i, STRENGTH] + 0.02 * kinds[i, FULL_STRENGTH])
        if floats[i, AMMO] >= kinds[i, FULL_AMMO] and floats[i, STRENGTH] >= kinds[i, FULL_STRENGTH]:
            ints[i, ORDER] = HOLD


@numba.njit(cache=True)
def mine_hits(ints: np.ndarray, floats: np.ndarray, mines: np.ndarray, damage: float, t: int, detected: np.ndarray,
              tally: np.ndarray) -> None:  # fmt: skip
    """Every living unit that moved this step and stands in a field mined by the other side takes ``damage``."""
    for g in range(ints.shape[0]):
        if ints[g, ALIVE] == 0:
            continue
        m = mines[ints[g, Y], ints[g, X]]
        if m != 0 and m != (1 if ints[g, SIDE] == OWN else 2) and floats[g, MOVE_POINTS] > 0:
            hit(ints, floats, g, damage, t, detected, tally)


@numba.njit(cache=True)
def held(ints: np.ndarray, n_own: int, box: np.ndarray, win_all: bool) -> int:
    """Whether the attacker holds the area this step: -1 when no own unit is left; under the ``"all"`` rule 1 when
    every living own unit stands in it; under ``"hold"`` 1 when one does and no living defender does; else 0."""
    any_alive, any_in, all_in = False, False, True
    for i in range(n_own):
        if ints[i, ALIVE] != 0:
            any_alive = True
            inside = in_box(box, ints[i, X], ints[i, Y])
            any_in = any_in or inside
            all_in = all_in and inside
    if not any_alive:
        return -1
    if win_all:
        return 1 if all_in else 0
    if not any_in:
        return 0
    for g in range(n_own, ints.shape[0]):
        if ints[g, ALIVE] != 0 and in_box(box, ints[g, X], ints[g, Y]):
            return 0
    return 1
