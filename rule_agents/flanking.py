"""The guide of level 3: a two-sided flanking attack, then the occupation of the area."""

from __future__ import annotations

import math

from relegsim_env.core.sim import ATTACK, MOVE, Command, Simulation, Unit, UnitCommand
from rule_agents.base import RuleAgent, destroy_orders, destroy_target, move_orders

FLANK_TIMEOUT = 60  # steps after which the attack goes in even if a wing is not in position
IN_POSITION = 2.5  # cells from the flank point that count as "in position"


def off_course(unit: Unit, point: tuple[int, int]) -> bool:
    """Whether ``unit`` is neither within ``IN_POSITION`` cells of its flank ``point`` nor under a move order whose
    goal is within ``IN_POSITION`` cells of it (the simulation's goal of a ``move left|right`` is the flank point)."""
    if math.dist((unit.x, unit.y), point) <= IN_POSITION:
        return False
    return not (unit.order == MOVE and math.dist(unit.order_args, point) <= IN_POSITION)


class FlankingAttackAgent(RuleAgent):
    """Splits the force into a left and a right wing, waits until both are in position, attacks, then occupies.

    Doctrine (paper §3.5: "attacking from opposite sites in a 2 vs. 1 scenario"):

    1. **Flank.** Wing *k* is sent ``move left`` / ``move right`` around the nearest known enemy.
    2. **Attack.** When both wings are within ``IN_POSITION`` cells of their flank points (or after
       ``FLANK_TIMEOUT`` steps, or when an enemy is already engaging), every unit attacks the nearest detected
       enemy, from its side, which yields crossfire.
    3. **Occupy.** With no known enemy left, the units move into the target area.

    It is sound but imperfect: it does not use cover or timing beyond the rendezvous, does not retreat, and
    commits to one enemy at a time. State: the flank points and the phase, reset every episode.

    Under a task (``sim.task``) it fights only the enemies the task needs gone: for ``occupy`` those standing in
    the target area (the task's), for ``destroy`` the named defender (moving to it until it is detected). The
    wings' ``move left|right`` flank the nearest known enemy, as the simulation reads that command.

    By default the flank order is spoken once per unit, when its flank point is assigned; with
    ``consistent_flank = True`` (:class:`ConsistentFlankingAttackAgent`) it is spoken again whenever the unit is
    :func:`off_course`.
    """

    consistent_flank = False

    def reset(self, sim: Simulation) -> None:
        self.flank_points: dict[int, tuple[int, int]] = {}
        self.sides: dict[int, str] = {}
        self.attacking = False
        self.started = sim.t

    @staticmethod
    def _targets(sim: Simulation, units: list[Unit]) -> dict[int, int | None]:
        """The nearest detected enemy of each unit (first on ties) among those the task needs gone (all without a
        task), ``None`` when none is detected."""
        known = [(e.index, e.x, e.y) for e in sim.enemies if e.alive and sim.detected[e.index]]
        if sim.task is not None:
            enemy = destroy_target(sim)
            known = [k for k in known if (k[0] == enemy if enemy is not None else sim.in_target(k[1], k[2]))]
        if not known:
            return dict.fromkeys((u.index for u in units), None)
        out: dict[int, int | None] = {}
        for u in units:
            x, y = u.cell
            out[u.index] = min(known, key=lambda e: math.hypot(e[1] - x, e[2] - y))[0]
        return out

    def _flank_orders(self, sim: Simulation, units: list[Unit]) -> list[Command]:
        """``move left|right`` for each unit without a flank point, which it gets now (with ``consistent_flank``, a
        unit :func:`off_course` first loses its point)."""
        if self.consistent_flank:
            for u in units:
                if u.index in self.flank_points and off_course(u, self.flank_points[u.index]):
                    del self.flank_points[u.index]
        out: list[Command] = []
        for u in units:
            if u.index not in self.flank_points:
                self.flank_points[u.index] = sim.flank_point(u, sim.objective_for(u), self.sides[u.index])
                out.append(UnitCommand(u.index, "move", side=self.sides[u.index]))
        return out

    def commands(self, sim: Simulation) -> list[Command]:
        units = sim.alive_own()
        if not hasattr(self, "attacking"):
            self.reset(sim)
        targets = self._targets(sim, units)
        if all(t is None for t in targets.values()):
            enemy = destroy_target(sim)
            if enemy is not None:  # not detected yet: close in on it
                return destroy_orders(sim, units, enemy, self.repeat_orders)
            return move_orders(sim, units, self.repeat_orders)
        if not self.sides:
            for k, u in enumerate(sorted(units, key=lambda u: u.index)):
                self.sides[u.index] = "left" if k % 2 == 0 else "right"
        out: list[Command] = []
        if not self.attacking:
            out = self._flank_orders(sim, units)
            ready = all(
                math.hypot(u.x - self.flank_points[u.index][0], u.y - self.flank_points[u.index][1]) <= IN_POSITION
                for u in units
                if u.index in self.flank_points
            )
            engaged = any(sim.t - u.last_hit <= 1 for u in units)
            if ready or engaged or sim.t - self.started >= FLANK_TIMEOUT or len(units) == 1:
                self.attacking = True
                out = []
        if self.attacking:
            for u in units:
                t = targets[u.index]
                if t is not None and (self.repeat_orders or not (u.order == ATTACK and u.order_args[0] == t)):
                    out.append(UnitCommand(u.index, "attack", enemy=t))
        return out


class ConsistentFlankingAttackAgent(FlankingAttackAgent):
    """:class:`FlankingAttackAgent` whose flank-phase answer is a function of the state, not of what it has said.

    The parent speaks ``move left|right`` once per unit, when it assigns the unit's flank point, and then says
    nothing until the attack, whatever the unit does. Under IOBC the agent's own sentence is executed, so an agent
    that did not flank at that step is labelled "say nothing" for the rest of the flank phase (up to
    ``FLANK_TIMEOUT`` steps) in exactly the states where the guide itself would be flanking: 92-98 % of the
    flank-phase labels off the guide's path (docs/results.md, the level-3 diagnosis, §2). Here, before each
    flank-phase answer, a unit that is :func:`off_course` (neither within ``IN_POSITION`` of its flank point nor
    under a move order towards it) loses its point, so the guide assigns it again from the unit's cell now (as the
    simulation computes the point of a ``move left|right`` given now) and speaks the order again.

    When its own orders are executed its units are always on course, so acting alone it plays exactly the parent's
    episodes (the same sentences and outcomes), and the parent's documented win rates hold for it too.

    Why a separate class and not the parent's default: the parent is level 3's guide in every IOBC run (the level
    table's entry point), so changing it would change the labels, and so the results, of every IOBC run on level 3
    recorded so far, while nothing yet shows that the consistent labels train better (that is the 5-seed test of
    the diagnosis, §3). It is opted into by name instead, e.g.
    ``env_kwargs={"guides": {3: "rule_agents:ConsistentFlankingAttackAgent"}}`` or compare's ``iobc_consistent``
    and ``adaptive_consistent`` arms.
    """

    consistent_flank = True
