"""Guides that re-issue their standing orders at every step (a consistent behavior-cloning target)."""

from __future__ import annotations

from rule_agents.flanking import FlankingAttackAgent
from rule_agents.move_to_position import MoveToCenterAgent, MoveToPositionAgent


class RepeatingMoveToPositionAgent(MoveToPositionAgent):
    """:class:`MoveToPositionAgent` that names every unit's move at every step until the unit is in place."""

    repeat_orders = True


class RepeatingFlankingAttackAgent(FlankingAttackAgent):
    """:class:`FlankingAttackAgent` that re-issues its attack and occupation orders at every step."""

    repeat_orders = True


class RepeatingMoveToCenterAgent(MoveToCenterAgent):
    """:class:`MoveToCenterAgent` that names every unit's move at every step until the unit is in place."""

    repeat_orders = True
