"""Rule-based guides for ReLeGSim (paper §3.5, §3.8): cheap experts that answer a token sentence every step."""

from rule_agents.base import RuleAgent
from rule_agents.flanking import ConsistentFlankingAttackAgent, FlankingAttackAgent
from rule_agents.move_to_position import MoveToCenterAgent, MoveToPositionAgent
from rule_agents.random_agent import RandomValidAgent
from rule_agents.repeating import (
    RepeatingFlankingAttackAgent,
    RepeatingMoveToCenterAgent,
    RepeatingMoveToPositionAgent,
)
from rule_agents.version import __version__

__all__ = [
    "ConsistentFlankingAttackAgent",
    "FlankingAttackAgent",
    "MoveToCenterAgent",
    "MoveToPositionAgent",
    "RandomValidAgent",
    "RepeatingFlankingAttackAgent",
    "RepeatingMoveToCenterAgent",
    "RepeatingMoveToPositionAgent",
    "RuleAgent",
    "__version__",
]
