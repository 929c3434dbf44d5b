"""The battle itself: units, orders, movement, sensing, combat, support, the scripted defender, win and loss.

One :class:`Simulation` is one episode. Commands come in as :class:`UnitCommand` / :class:`DropCommand`
(the language module parses token sentences into them); :meth:`Simulation.step` advances one decision step.
Unit counts are small (at most a few dozen pairs), so per-unit logic is plain Python; what grows with the map
or with the pairs (path fields, view sheds, sight and detection between the sides) runs in the compiled loops of
:mod:`relegsim_env.core.kernels`, through cached terrain queries and one :meth:`Simulation._contacts` per phase.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from relegsim_env.core import kernels
from relegsim_env.core.levels import MAX_ENEMY_UNITS, SUPPORT_KINDS, UNIT_KINDS, UnitKind
from relegsim_env.core.scenario import Scenario

OWN, ENEMY = 0, 1
# Postures
NORMAL, HIDDEN, OBSERVING = 0, 1, 2
# Order kinds (also the order code in the observation vector)
ORDER_KINDS = ("hold", "move", "attack", "observe", "hide", "recharge")
HOLD, MOVE, ATTACK, OBSERVE, HIDE, RECHARGE = range(len(ORDER_KINDS))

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


@dataclass(frozen=True)
class UnitCommand:
    """An order for one own unit: ``own_entity <unit> <verb> ...``.

    :param unit: own unit index
    :param verb: ``move``, ``attack``, ``observe``, ``scan``, ``hide`` or ``recharge``
    :param x: move target column (``move x X y Y``)
    :param y: move target row
    :param enemy: enemy index (``attack enemy_entity E``)
    :param side: ``left``/``right`` for flanking moves and flanking attacks
    """

    unit: int
    verb: str
    x: int | None = None
    y: int | None = None
    enemy: int | None = None
    side: str | None = None


@dataclass(frozen=True)
class DropCommand:
    """A support call: ``drop <asset> x X y Y``."""

    asset: str
    x: int
    y: int


Command = UnitCommand | DropCommand


Contacts = tuple[list[list[float]], list[list[bool]], list[list[bool]], list[list[bool]]]
"""``(distance, sight, own unit i detects enemy j, enemy j detects own unit i)``: see ``Simulation._contacts``."""


class Unit:
    """One unit of either side. Positions are integer cells ``(x, y)``."""

    __slots__ = (
        "alive",
        "ammo",
        "arrived",
        "exposed_until",
        "home",
        "index",
        "kind",
        "last_hit",
        "move_points",
        "order",
        "order_args",
        "posture",
        "side",
        "strength",
        "waypoint",
        "x",
        "y",
    )

    def __init__(self, index: int, side: int, kind: UnitKind, cell: tuple[int, int], arrived: bool = True) -> None:
        self.index = index
        self.side = side
        self.kind = kind
        self.x, self.y = cell
        self.home = cell
        self.strength = kind.strength
        self.ammo = kind.ammunition
        self.alive = arrived
        self.arrived = arrived
        self.posture = NORMAL
        self.order = HOLD
        self.order_args: tuple[int, int] = (cell[0], cell[1])  # move target, or (enemy index, 0)
        self.waypoint: tuple[int, int] | None = None
        self.move_points = 0.0
        self.last_hit = -100
        self.exposed_until = -1

    @property
    def cell(self) -> tuple[int, int]:
        return self.x, self.y

    def distance(self, other: Unit) -> float:
        return math.hypot(self.x - other.x, self.y - other.y)


class Simulation:
    """One episode of the battle.

    :param scenario: the generated scenario
    :param rng: the env's generator (the only source of randomness)
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator) -> None:
        self.scenario = scenario
        self.level = scenario.level
        self.terrain = scenario.terrain
        self.rng = rng
        self.size = n = self.terrain.size
        self.t = 0
        self.own = [
            Unit(i, OWN, UNIT_KINDS[k], c) for i, (k, c) in enumerate(zip(self.level.own, scenario.own_cells, strict=True))
        ]
        self.enemies = [
            Unit(i, ENEMY, UNIT_KINDS[k], c)
            for i, (k, c) in enumerate(zip(self.level.enemies, scenario.enemy_cells, strict=True))
        ]
        base = len(self.enemies)
        for j, (k, c) in enumerate(zip(self.level.reinforcements, scenario.reinforcement_cells, strict=True)):
            self.enemies.append(Unit(base + j, ENEMY, UNIT_KINDS[k], c, arrived=False))
        self.support_uses = self.level.support_uses()
        self.pending: list[tuple[int, str, int, int]] = []  # (effect step, asset, x, y)
        self.reveals: list[tuple[int, int, int, int]] = []  # (until step, x, y, radius)
        self.mines = np.zeros((n, n), dtype=np.int8)  # 0: none, 1: laid by own side, 2: by the defender
        self.has_mines = False  # whether any mine was ever laid (skips the mine planes' work on most levels)
        for mx, my in scenario.minefields:
            self._lay_mines(mx, my, SUPPORT_KINDS["mines"].radius, ENEMY)
        self.known_mines = np.zeros((n, n), dtype=bool)
        self.detected = np.zeros(MAX_ENEMY_UNITS, dtype=bool)
        self.last_known = np.zeros((MAX_ENEMY_UNITS, 2), dtype=np.int64)
        self.last_seen = np.full(MAX_ENEMY_UNITS, -(10**6), dtype=np.int64)
        self.visible = np.ones((n, n), dtype=bool)
        self.hold_count = 0
        self.outcome: str | None = None  # "win" / "loss"
        self.damage_dealt = 0.0
        self.damage_taken = 0.0
        self.flank_offset = max(4, n // 8)
        self._sense()

    # ------------------------------------------------------------------ queries used by the language and guides
    def alive_own(self) -> list[Unit]:
        return [u for u in self.own if u.alive]

    def in_target(self, x: int, y: int) -> bool:
        x0, y0, x1, y1 = self.scenario.target
        return x0 <= x <= x1 and y0 <= y <= y1

    def known_enemy_cell(self, index: int) -> tuple[int, int]:
        """Where the attacker believes enemy ``index`` is (its true cell while detected)."""
        e = self.enemies[index]
        if self.detected[index]:
            return e.cell
        return int(self.last_known[index, 0]), int(self.last_known[index, 1])

    def in_contact(self, unit: Unit) -> bool:
        """Whether a detected enemy is within the unit's sensor range or it was hit recently."""
        if self.t - unit.last_hit < RECHARGE_QUIET_STEPS:
            return True
        for e in self.enemies:
            if e.alive and self.detected[e.index] and unit.distance(e) <= unit.kind.sensor_range:
                return True
        return False

    def flank_point(self, unit: Unit, objective: tuple[int, int], side: str) -> tuple[int, int]:
        """A passable cell beside ``objective`` on the unit's ``side`` (left/right as seen from the unit)."""
        dx, dy = objective[0] - unit.x, objective[1] - unit.y
        d = math.hypot(dx, dy) or 1.0
        ux, uy = dx / d, dy / d
        lx, ly = (uy, -ux) if side == "left" else (-uy, ux)  # screen coordinates: y grows downwards
        off = self.flank_offset
        px = objective[0] + lx * off - ux * 1.5
        py = objective[1] + ly * off - uy * 1.5
        px = int(np.clip(round(px), 0, self.size - 1))
        py = int(np.clip(round(py), 0, self.size - 1))
        return self.terrain.nearest_passable(px, py)

    def objective_for(self, unit: Unit) -> tuple[int, int]:
        """Nearest known enemy if any, else the target area's centre: what ``move left|right`` flanks."""
        best, best_d = None, math.inf
        for e in self.enemies:
            if e.alive and self.last_seen[e.index] > -(10**6):
                cx, cy = self.known_enemy_cell(e.index)
                d = math.hypot(cx - unit.x, cy - unit.y)
                if d < best_d:
                    best, best_d = (cx, cy), d
        return best if best is not None else self.scenario.target_center

    # ------------------------------------------------------------------ commands
    def apply(self, commands: list[Command]) -> int:
        """Give orders; returns how many were impossible in the current state (and were skipped)."""
        invalid = 0
        for cmd in commands:
            if isinstance(cmd, DropCommand):
                if self.support_uses.get(cmd.asset, 0) <= 0 or not (0 <= cmd.x < self.size and 0 <= cmd.y < self.size):
                    invalid += 1
                    continue
                self.support_uses[cmd.asset] -= 1
                kind = SUPPORT_KINDS[cmd.asset]
                self.pending.append((self.t + kind.delay, cmd.asset, cmd.x, cmd.y))
                continue
            if not (0 <= cmd.unit < len(self.own)) or not self.own[cmd.unit].alive:
                invalid += 1
                continue
            if not self._order(self.own[cmd.unit], cmd):
                invalid += 1
        return invalid

    def _order(self, u: Unit, cmd: UnitCommand) -> bool:
        u.posture = NORMAL
        u.waypoint = None
        if cmd.verb == "move":
            if cmd.side is not None:
                tx, ty = self.flank_point(u, self.objective_for(u), cmd.side)
            elif cmd.x is not None and cmd.y is not None and 0 <= cmd.x < self.size and 0 <= cmd.y < self.size:
                tx, ty = self.terrain.nearest_passable(cmd.x, cmd.y)
            else:
                return False
            u.order, u.order_args = MOVE, (tx, ty)
        elif cmd.verb == "attack":
            e = cmd.enemy
            if e is None or not (0 <= e < len(self.enemies)) or not self.enemies[e].alive or not self.detected[e]:
                return False
            u.order, u.order_args = ATTACK, (e, 0)
            if cmd.side is not None:
                u.waypoint = self.flank_point(u, self.known_enemy_cell(e), cmd.side)
        elif cmd.verb == "observe":
            u.order, u.posture = OBSERVE, OBSERVING
        elif cmd.verb == "hide":
            u.order, u.posture = HIDE, HIDDEN
        elif cmd.verb == "recharge":
            u.order = RECHARGE
        elif cmd.verb == "scan":
            u.order = HOLD
            self._scan(u)
        else:
            return False
        if u.order in (HOLD, OBSERVE, HIDE, RECHARGE):
            u.order_args = (u.x, u.y)
        return True

    def _scan(self, u: Unit) -> None:
        """Active sweep: reveals enemies within twice the sensor range, through concealment and cover, this step."""
        u.ammo = max(0.0, u.ammo - SCAN_COST)
        u.exposed_until = self.t + EXPOSED_STEPS
        self.reveals.append((self.t + 1, u.x, u.y, int(u.kind.sensor_range * SCAN_RANGE)))

    def _lay_mines(self, x: int, y: int, radius: int, side: int) -> None:
        y0, y1, x0, x1 = max(0, y - radius), y + radius + 1, max(0, x - radius), x + radius + 1
        area = self.mines[y0:y1, x0:x1]
        passable = self.terrain.passable[y0:y1, x0:x1]
        area[passable] = 1 if side == OWN else 2
        self.has_mines = True

    # ------------------------------------------------------------------ the step
    def step(self) -> None:
        """Advance one decision step: defender decisions, movement, support, sensing, fire, win/loss."""
        if self.outcome is not None:
            return
        self._arrivals()
        self._defender_orders()
        occupied = {u.cell for u in self.own if u.alive} | {e.cell for e in self.enemies if e.alive}
        for u in self.own:
            if u.alive:
                self._advance(u, occupied)
        for e in self.enemies:
            if e.alive:
                self._advance(e, occupied)
        self._support()
        self._mines()
        contacts = self._contacts()  # after movement, support and mines: who sees and detects whom now
        self._sense(contacts)
        self._fire(contacts)
        self._recharge()
        self.t += 1
        self._judge()

    def _arrivals(self) -> None:
        if self.level.reinforce_at and self.t == self.level.reinforce_at:
            for e in self.enemies:
                if not e.arrived:
                    e.arrived = e.alive = True
                    e.home = self._free_home(e)
                    e.order, e.order_args = MOVE, e.home

    def _free_home(self, e: Unit) -> tuple[int, int]:
        x0, y0, x1, y1 = self.scenario.target
        taken = {d.home for d in self.enemies if d.alive and d is not e}
        for _ in range(20):
            c = (int(self.rng.integers(x0, x1 + 1)), int(self.rng.integers(y0, y1 + 1)))
            if c not in taken and self.terrain.passable[c[1], c[0]]:
                return c
        return self.scenario.target_center

    def _advance(self, u: Unit, occupied: set[tuple[int, int]]) -> None:
        """Move along the cheapest path towards the unit's current goal, spending movement points."""
        goal = self._goal(u)
        if goal is None or goal == u.cell:
            u.move_points = 0.0
            return
        target = goal[1] * self.size + goal[0]
        u.move_points = min(u.move_points + u.kind.speed, 2.0 * u.kind.speed + 2.0)
        for _ in range(4):
            here = u.y * self.size + u.x
            # The field only has to reach as far as this unit (and the neighbours it may sidestep to).
            dist, pred = self.terrain.distances_to(target, near=here, margin=SIDESTEP_SLACK)
            nxt = int(pred[here])
            if nxt < 0 or not math.isfinite(dist[here]):
                return
            nx, ny = nxt % self.size, nxt // self.size
            if (nx, ny) in occupied:
                side = self._sidestep(u, dist, occupied)
                if side is None:
                    return
                nx, ny = side
            cost = self.terrain.move_cost[ny, nx] * (1.41 if nx != u.x and ny != u.y else 1.0)
            if u.move_points < cost:
                return
            occupied.discard(u.cell)
            occupied.add((nx, ny))
            u.x, u.y = nx, ny
            u.move_points -= cost
            if self.mines[ny, nx] and self.mines[ny, nx] != (1 if u.side == OWN else 2):
                self._hit(u, 2 * SUPPORT_KINDS["mines"].damage, None)
                if u.side == OWN:
                    self.known_mines[ny, nx] = True
                return  # a mine stops the move for this step
            if (nx, ny) == goal:
                return

    def _sidestep(self, u: Unit, dist: np.ndarray, occupied: set[tuple[int, int]]) -> tuple[int, int] | None:
        """The free neighbour closest to the goal, if it is not much farther than here (units flow around each other)."""
        here = dist[u.y * self.size + u.x]
        best, best_d = None, here + SIDESTEP_SLACK
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                nx, ny = u.x + dx, u.y + dy
                if (dx or dy) and 0 <= nx < self.size and 0 <= ny < self.size and (nx, ny) not in occupied:
                    d = dist[ny * self.size + nx]
                    if d < best_d:
                        best, best_d = (nx, ny), d
        return best

    def _goal(self, u: Unit) -> tuple[int, int] | None:
        if u.order == MOVE:
            if u.cell == u.order_args:
                u.order = HOLD
                return None
            return u.order_args
        if u.order == ATTACK:
            target = self.enemies[u.order_args[0]] if u.side == OWN else self.own[u.order_args[0]]
            if not target.alive:
                u.order, u.order_args, u.waypoint = HOLD, u.cell, None
                return None
            if u.waypoint is not None:
                if math.hypot(u.waypoint[0] - u.x, u.waypoint[1] - u.y) <= 2.0:
                    u.waypoint = None
                else:
                    return u.waypoint
            tcell = self.known_enemy_cell(target.index) if u.side == OWN else target.cell
            if math.hypot(tcell[0] - u.x, tcell[1] - u.y) <= 0.8 * u.kind.weapon_range and self._can_see(u, target):
                return None  # in range: stand and fire
            return tcell
        return None

    def _can_see(self, a: Unit, b: Unit) -> bool:
        return self.terrain.line_of_sight(a.x, a.y, b.x, b.y)

    # ------------------------------------------------------------------ sensing
    def _detects(self, observer: Unit, target: Unit) -> bool:
        """Whether ``observer`` detects ``target`` now (the rule is in :meth:`_contacts`)."""
        return bool(self._contacts([observer], [target])[2][0][0])

    def _contacts(self, side_a: list[Unit] | None = None, side_b: list[Unit] | None = None) -> Contacts:
        """Distances, lines of sight and detections between all own units and all enemies (or two given lists).

        Detection: the target is in sight and within the observer's sensor range (x1.5 while observing),
        shortened by the concealment of the target's cell and to ``HIDE_DETECTION`` of it while the target hides;
        an own unit that scanned in the last ``EXPOSED_STEPS`` steps is detected within twice the sensor range
        anyway; within 1.5 cells always. The pairwise loops run in :func:`kernels.contacts`.
        """
        a = self.own if side_a is None else side_a
        b = self.enemies if side_b is None else side_b
        if not a or not b:
            return [[] for _ in a], [[] for _ in a], [[] for _ in a], [[] for _ in b]
        dist, sees, a_finds, b_finds = kernels.contacts(
            self._unit_table(a), self._unit_table(b), self.terrain.los_block, self.terrain.elevation
        )
        return dist.tolist(), sees.tolist(), a_finds.tolist(), b_finds.tolist()

    def _unit_table(self, units: list[Unit]) -> np.ndarray:
        """Rows ``(x, y, reach, floor, weapon range, shrink, exposed)`` for :func:`kernels.contacts`."""
        conceal = self.terrain.concealment
        rows = [
            (
                u.x,
                u.y,
                u.kind.sensor_range * (OBSERVE_SENSOR if u.posture == OBSERVING else 1.0),
                u.kind.sensor_range * SCAN_RANGE,
                u.kind.weapon_range,
                (1.0 - float(conceal[u.y, u.x])) * (HIDE_DETECTION if u.posture == HIDDEN else 1.0),
                float(u.side == OWN and self.t <= u.exposed_until),
            )
            for u in units
        ]
        return np.array(rows, dtype=np.float64).reshape(-1, 7)

    def _sense(self, contacts: Contacts | None = None) -> None:
        """Update the attacker's picture: detections, last-known positions, visible cells, known mines."""
        self.reveals = [r for r in self.reveals if r[0] >= self.t]
        if not self.level.fog:
            for e in self.enemies:
                self.detected[e.index] = e.alive
                if e.alive:
                    self.last_known[e.index] = e.cell
                    self.last_seen[e.index] = self.t
            if self.has_mines:
                self.known_mines = self.mines > 0
            return
        own = [u for u in self.own if u.alive]
        finds = (contacts or self._contacts())[2]
        found = [any(finds[u.index][e.index] for u in own) for e in self.enemies]
        for e in self.enemies:
            seen = False
            if e.alive:
                seen = found[e.index] or any(math.hypot(e.x - rx, e.y - ry) <= rr for _, rx, ry, rr in self.reveals)
            self.detected[e.index] = seen
            if seen:
                self.last_known[e.index] = e.cell
                self.last_seen[e.index] = self.t
        views = [
            self.terrain.view(u.x, u.y, int(u.kind.sensor_range * (OBSERVE_SENSOR if u.posture == OBSERVING else 1.0)))
            for u in own
        ]
        self.visible = np.logical_or.reduce(views) if views else np.zeros_like(self.visible)
        if self.has_mines:
            self.known_mines |= (self.mines > 0) & self.visible

    # ------------------------------------------------------------------ combat
    def _shots(self, contacts: Contacts) -> list[tuple[Unit, Unit, float]]:
        """Who fires at whom this step, and at what rate."""
        shots: list[tuple[Unit, Unit, float]] = []
        dist, sees, _, found = contacts
        detected = self.detected[: len(self.enemies)].tolist()
        for u in self.own:
            if not u.alive or u.posture == HIDDEN:
                continue
            target, rate = None, RETURN_FIRE_RATE
            d, s = dist[u.index], sees[u.index]
            if u.order == ATTACK:
                j = u.order_args[0]
                if self.enemies[j].alive and d[j] <= u.kind.weapon_range and detected[j] and s[j]:
                    target, rate = self.enemies[j], 1.0
            if target is None:  # return fire at the nearest detected enemy in sight
                target = _nearest(u, self.enemies, d, [k and v for k, v in zip(detected, s, strict=True)])
            if target is not None:
                shots.append((u, target, rate))
        for e in self.enemies:
            if e.alive:
                target = _nearest(e, self.own, [row[e.index] for row in dist], found[e.index])
                if target is not None:
                    shots.append((e, target, 1.0))
        return shots

    def _fire(self, contacts: Contacts) -> None:
        """Everyone who has a target in range and sight fires; damage is applied simultaneously."""
        shots = self._shots(contacts)
        # Crossfire: a defender engaged from two well-separated bearings loses its entrenchment.
        bearings: dict[int, list[float]] = {}
        for s, t, _ in shots:
            if s.side == OWN:
                bearings.setdefault(t.index, []).append(math.atan2(s.y - t.y, s.x - t.x))
        flanked = {i for i, bs in bearings.items() if _max_separation(bs) >= CROSSFIRE_ANGLE}
        hits: list[tuple[Unit, float, Unit]] = []
        for s, t, rate in shots:
            d = s.distance(t)
            power = s.kind.firepower * math.sqrt(max(s.strength, 0.0) / s.kind.strength) * rate
            power *= 1.0 if s.ammo > 0 else 0.1
            s.ammo = max(0.0, s.ammo - rate)
            falloff = 1.0 - 0.5 * d / s.kind.weapon_range
            elev = min(1.4, max(0.6, 1.0 + 1.5 * float(self.terrain.elevation[s.y, s.x] - self.terrain.elevation[t.y, t.x])))
            cover = float(self.terrain.cover[t.y, t.x])
            if t.side == ENEMY and t.order == HOLD and self.in_target(t.x, t.y) and t.index not in flanked:
                cover += DUG_IN_COVER
            if t.posture == HIDDEN:
                cover += 0.2
            dmg = power * falloff * elev * (1.0 - min(cover, 0.85))
            if s.side == OWN and t.index in flanked:
                dmg *= CROSSFIRE_BONUS
            hits.append((t, dmg, s))
        for t, dmg, s in hits:
            self._hit(t, dmg, s)
        # A defender that fired gives its position away to the unit it fired at (muzzle flash).
        for s, t, _ in shots:
            if s.side == ENEMY and s.alive and self.level.fog and s.distance(t) <= t.kind.sensor_range:
                self.detected[s.index] = True
                self.last_known[s.index] = s.cell
                self.last_seen[s.index] = self.t

    def _hit(self, t: Unit, dmg: float, source: Unit | None) -> None:
        if not t.alive or dmg <= 0:
            return
        dmg = min(dmg, t.strength)
        t.strength -= dmg
        t.last_hit = self.t
        if t.side == OWN:
            self.damage_taken += dmg
        else:
            self.damage_dealt += dmg
        if t.strength <= 1e-6:
            t.strength = 0.0
            t.alive = False
            if t.side == ENEMY:
                self.detected[t.index] = False

    def _support(self) -> None:
        due = [p for p in self.pending if p[0] <= self.t]
        self.pending = [p for p in self.pending if p[0] > self.t]
        for _, asset, x, y in due:
            kind = SUPPORT_KINDS[asset]
            if asset == "mines":
                self._lay_mines(x, y, kind.radius, OWN)
                continue
            for u in self.own + self.enemies:
                if u.alive and max(abs(u.x - x), abs(u.y - y)) <= kind.radius:
                    self._hit(u, kind.damage * (1.0 - float(self.terrain.cover[u.y, u.x])), None)
            if kind.reveal_steps:
                self.reveals.append((self.t + kind.reveal_steps, x, y, kind.radius + 3))

    def _mines(self) -> None:
        dmg = SUPPORT_KINDS["mines"].damage
        for u in self.own + self.enemies:
            m = self.mines[u.y, u.x] if u.alive else 0
            if m and m != (1 if u.side == OWN else 2) and u.move_points > 0:
                self._hit(u, dmg, None)

    def _recharge(self) -> None:
        for u in self.own:
            if u.alive and u.order == RECHARGE:
                if self.in_contact(u):
                    continue
                u.ammo = min(u.kind.ammunition, u.ammo + 0.1 * u.kind.ammunition)
                u.strength = min(u.kind.strength, u.strength + 0.02 * u.kind.strength)
                if u.ammo >= u.kind.ammunition and u.strength >= u.kind.strength:
                    u.order = HOLD

    # ------------------------------------------------------------------ the defender
    def _defender_orders(self) -> None:
        """Scripted defence: hold the area and engage; on higher levels reposition or counter-attack."""
        style = self.level.defender
        own = [u for u in self.own if u.alive]
        found: list[list[bool]] | None = None  # who detects whom before movement; only asked for when it matters
        for e in self.enemies:
            if not e.alive:
                continue
            if e.order == MOVE and e.cell != e.order_args:
                continue  # finish the current move (reinforcements, repositioning)
            seen: list[Unit] = []
            if style != "hold" or e.order == ATTACK:
                found = self._contacts()[3] if found is None else found
                seen = [u for u in own if found[e.index][u.index]]
            if style == "counterattack" and seen:
                weak = min(seen, key=lambda u: u.strength)
                if weak.strength < 0.7 * e.strength and e.distance(weak) <= 12:
                    e.order, e.order_args = ATTACK, (weak.index, 0)
                    continue
            if e.order == ATTACK and not self.in_target(e.x, e.y) and not seen:
                e.order, e.order_args = MOVE, e.home  # lost contact: fall back to the area
                continue
            if style in ("reposition", "counterattack") and seen and self.t % 10 == 0:
                threat = min(seen, key=e.distance)
                e.order, e.order_args = MOVE, self._cover_towards(e, threat)
                continue
            if e.order != ATTACK and e.cell == e.order_args:
                e.order = HOLD

    def _cover_towards(self, e: Unit, threat: Unit) -> tuple[int, int]:
        """The best-covered free cell of the target area that still faces ``threat``."""
        x0, y0, x1, y1 = self.scenario.target
        best, best_score = e.cell, -math.inf
        taken = {d.cell for d in self.enemies if d.alive and d is not e}
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                if (x, y) in taken or not self.terrain.passable[y, x]:
                    continue
                score = float(self.terrain.cover[y, x]) - 0.05 * math.hypot(x - threat.x, y - threat.y)
                score -= 0.02 * math.hypot(x - e.x, y - e.y)
                if score > best_score:
                    best, best_score = (x, y), score
        return best

    # ------------------------------------------------------------------ outcome
    def _judge(self) -> None:
        own = [u for u in self.own if u.alive]
        if not own:
            self.outcome = "loss"
            return
        if self.level.win_rule == "all":
            held = all(self.in_target(u.x, u.y) for u in own)
        else:
            held = any(self.in_target(u.x, u.y) for u in own) and not any(
                e.alive and self.in_target(e.x, e.y) for e in self.enemies
            )
        self.hold_count = self.hold_count + 1 if held else 0
        needed = 1 if self.level.win_rule == "all" else self.level.hold_steps
        if self.hold_count >= needed:
            self.outcome = "win"
        elif self.t >= self.level.max_steps:
            self.outcome = "loss"


def _max_separation(angles: list[float]) -> float:
    best = 0.0
    for i, a in enumerate(angles):
        for b in angles[i + 1 :]:
            d = abs(a - b) % (2 * math.pi)
            best = max(best, min(d, 2 * math.pi - d))
    return best


def _nearest(shooter: Unit, others: list[Unit], dist: list[float], allowed: list[bool]) -> Unit | None:
    """The nearest living unit of ``others`` within the shooter's weapon range among those ``allowed`` (first on ties)."""
    best, best_d = None, math.inf
    for o, d, ok in zip(others, dist, allowed, strict=True):
        if ok and o.alive and d <= shooter.kind.weapon_range and d < best_d:
            best, best_d = o, d
    return best
