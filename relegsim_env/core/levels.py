"""The tables that define the game: unit kinds, support assets and THE level table.

One table drives scenario generation (:mod:`relegsim_env.core.scenario`), Gymnasium registration
(:mod:`relegsim_env.registration`) and the documentation (``docs/gen_tables.py``). Change a level here
and all three follow.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from relegsim_env.core.terrain import TerrainParams
from relegsim_env.errors import ReLeGSimError, ReLeGSimTypeError


@dataclass(frozen=True)
class UnitKind:
    """A kind of ground unit.

    :param name: kind name
    :param strength: troops at full strength (the unit is destroyed at 0)
    :param ammunition: rounds at full supply; firing without any is 10x weaker
    :param speed: movement points per step (entering a cell costs its field type's ``move_cost``)
    :param weapon_range: cells within which the unit can engage
    :param sensor_range: cells within which the unit detects (before concealment)
    :param firepower: damage per step at full strength and rate
    """

    name: str
    strength: float
    ammunition: float
    speed: float
    weapon_range: float
    sensor_range: float
    firepower: float


UNIT_KINDS: dict[str, UnitKind] = {
    k.name: k
    for k in (
        UnitKind("company", 100.0, 80.0, 0.8, 5.0, 8.0, 5.0),
        UnitKind("platoon", 40.0, 50.0, 1.0, 4.5, 8.0, 2.6),
        UnitKind("recon", 12.0, 20.0, 1.6, 3.0, 13.0, 0.6),
    )
}


@dataclass(frozen=True)
class SupportKind:
    """An asset the attacker calls onto a cell with ``drop <asset> x X y Y``.

    :param name: asset name (also its token)
    :param radius: cells around the aim point that it affects
    :param damage: damage to every unit (of either side) in the radius; for mines, per step spent in the field
    :param delay: steps between the call and the effect
    :param reveal_steps: steps during which the area (radius + 3) is revealed through fog
    """

    name: str
    radius: int
    damage: float
    delay: int
    reveal_steps: int


SUPPORT_KINDS: dict[str, SupportKind] = {
    k.name: k
    for k in (
        SupportKind("artillery", 2, 22.0, 2, 0),
        SupportKind("attack_helicopter", 2, 16.0, 0, 4),
        SupportKind("close_air_support", 1, 40.0, 1, 1),
        SupportKind("mines", 1, 6.0, 0, 0),
    )
}
SUPPORT_NAMES: tuple[str, ...] = tuple(SUPPORT_KINDS)


@dataclass(frozen=True)
class Level:
    """One row of the curriculum.

    :param index: 1-based level number
    :param name: short name
    :param description: what the level adds, for the docs
    :param own: attacker unit kinds, in index order (``own_entity 0`` is the first)
    :param enemies: defender unit kinds present at the start
    :param reinforcements: defender kinds that arrive at ``reinforce_at`` steps from behind the target area
    :param terrain: terrain generation parameters
    :param target_distance: distance from the attacker's start zone to the target, as a share of the map size
    :param target_radius: half-width of the square target area in cells
    :param fog: partial observation (enemies known only when detected); without fog every defender is visible
    :param support: uses of each support asset
    :param defender_mines: minefields the defender lays around the target area
    :param defender: ``"hold"``, ``"reposition"`` (moves within the area towards cover facing the threat)
        or ``"counterattack"`` (also leaves the area to strike weak or close attackers)
    :param reinforce_at: step at which reinforcements arrive (0 = none)
    :param max_steps: the attacker loses when this many steps pass without a win
    :param win_rule: ``"all"``: every living attacker stands in the area; ``"hold"``: an attacker holds the area,
        free of defenders, for ``hold_steps`` consecutive steps
    :param hold_steps: steps the area must be held under ``"hold"``
    :param guide: entry point of the rule-based guide for this level, or ``None``
    :param tier: ``"training"`` or ``"operations"`` (the large joint scenarios of the operations set)
    """

    index: int
    name: str
    description: str
    own: tuple[str, ...]
    enemies: tuple[str, ...] = ()
    reinforcements: tuple[str, ...] = ()
    terrain: TerrainParams = field(default_factory=TerrainParams)
    target_distance: float = 0.5
    target_radius: int = 2
    fog: bool = True
    support: tuple[tuple[str, int], ...] = ()
    defender_mines: int = 0
    defender: str = "hold"
    reinforce_at: int = 0
    max_steps: int = 200
    win_rule: str = "hold"
    hold_steps: int = 3
    guide: str | None = None
    tier: str = "training"

    def support_uses(self) -> dict[str, int]:
        """Uses of every support asset, in :data:`SUPPORT_NAMES` order (0 for those the level lacks)."""
        uses = dict.fromkeys(SUPPORT_NAMES, 0)
        uses.update(dict(self.support))
        return uses


MOVE_GUIDE = "rule_agents:MoveToPositionAgent"
FLANK_GUIDE = "rule_agents:FlankingAttackAgent"

LEVELS: tuple[Level, ...] = (
    Level(1, "move", "Move one platoon to a position over easy ground.", ("platoon",),
          terrain=TerrainParams(forest=0.05, hills=0.03), target_distance=0.3, target_radius=1,
          fog=False, max_steps=80, win_rule="all", guide=MOVE_GUIDE),
    Level(2, "march", "Move three units through forest and across a river (bridges only).",
          ("platoon", "platoon", "recon"), terrain=TerrainParams(forest=0.25, hills=0.08, river=True),
          target_distance=0.55, target_radius=2, fog=False, max_steps=150, win_rule="all", guide=MOVE_GUIDE),
    Level(3, "flank", "2 vs 1: two platoons must take an area held by one dug-in platoon; flanking wins.",
          ("platoon", "platoon"), ("platoon",), terrain=TerrainParams(forest=0.12, hills=0.05),
          target_distance=0.45, fog=False, max_steps=160, guide=FLANK_GUIDE),
    Level(4, "fog", "Fog of war: the defender is hidden until detected; a recon unit helps.",
          ("platoon", "platoon", "recon"), ("platoon",), terrain=TerrainParams(forest=0.22, hills=0.08),
          target_distance=0.5, max_steps=200),
    Level(5, "defended", "Two defenders that reposition towards the threat.",
          ("company", "platoon", "recon"), ("platoon", "platoon"), terrain=TerrainParams(forest=0.22, hills=0.1, lakes=0.04),
          target_distance=0.55, defender="reposition", max_steps=220),
    Level(6, "fire support", "A company-sized defence; artillery is available.",
          ("company", "platoon", "platoon"), ("company", "platoon"), terrain=TerrainParams(forest=0.2, hills=0.1, urban=2),
          target_distance=0.6, support=(("artillery", 2),), max_steps=250),
    Level(7, "minefield", "Defender minefields around the area; own mines and artillery.",
          ("company", "platoon", "platoon", "recon"), ("company", "platoon"),
          terrain=TerrainParams(forest=0.2, hills=0.1, river=True), target_distance=0.6,
          support=(("artillery", 2), ("mines", 1)), defender_mines=3, defender="reposition", max_steps=260),
    Level(8, "combined arms", "A stronger, repositioning defence; helicopters join the artillery.",
          ("company", "company", "platoon", "recon"), ("company", "platoon", "platoon"),
          terrain=TerrainParams(forest=0.25, hills=0.12, lakes=0.04, urban=2), target_distance=0.65,
          support=(("artillery", 2), ("attack_helicopter", 1)), defender_mines=2, defender="reposition", max_steps=300),
    Level(9, "reinforcements", "Defender reinforcements arrive from behind the area mid-battle.",
          ("company", "company", "platoon", "platoon", "recon"), ("company", "platoon", "platoon"),
          reinforcements=("platoon", "platoon"), terrain=TerrainParams(forest=0.25, hills=0.12, river=True, urban=2),
          target_distance=0.65, support=(("artillery", 2), ("attack_helicopter", 1), ("mines", 1)),
          defender_mines=2, defender="reposition", reinforce_at=80, max_steps=320),
    Level(10, "counter-attack", "A defender that counter-attacks weak or close attackers.",
          ("company", "company", "platoon", "platoon", "recon", "recon"),
          ("company", "company", "platoon", "platoon", "platoon"),
          terrain=TerrainParams(forest=0.28, hills=0.12, lakes=0.05, urban=3), target_distance=0.7,
          support=(("artillery", 3), ("attack_helicopter", 1), ("close_air_support", 1), ("mines", 1)),
          defender_mines=3, defender="counterattack", max_steps=350),
    Level(11, "joint operation", "Joint operation: all assets, reinforcements, counter-attacks.",
          ("company", "company", "company", "platoon", "platoon", "recon", "recon"),
          ("company", "company", "platoon", "platoon", "platoon", "recon"), reinforcements=("platoon", "platoon"),
          terrain=TerrainParams(forest=0.28, hills=0.14, river=True, urban=3), target_distance=0.75,
          support=(("artillery", 3), ("attack_helicopter", 2), ("close_air_support", 1), ("mines", 2)),
          defender_mines=4, defender="counterattack", reinforce_at=100, max_steps=400, tier="operations"),
    Level(12, "battalion operation", "Battalion-size joint operation beyond the rule-based agents.",
          ("company", "company", "company", "platoon", "platoon", "platoon", "recon", "recon"),
          ("company", "company", "company", "platoon", "platoon", "platoon", "recon", "recon"),
          reinforcements=("company", "platoon", "platoon"),
          terrain=TerrainParams(forest=0.3, hills=0.15, lakes=0.05, river=True, urban=4), target_distance=0.8,
          support=(("artillery", 4), ("attack_helicopter", 2), ("close_air_support", 2), ("mines", 2)),
          defender_mines=5, defender="counterattack", reinforce_at=120, max_steps=450, tier="operations"),
)  # fmt: skip

NUM_LEVELS = len(LEVELS)
MAX_OWN_UNITS = max(len(lv.own) for lv in LEVELS)
MAX_ENEMY_UNITS = max(len(lv.enemies) + len(lv.reinforcements) for lv in LEVELS)
DEFAULT_GUIDED_LEVELS: tuple[int, ...] = tuple(lv.index for lv in LEVELS if lv.guide is not None)


def get_level(index: int) -> Level:
    """The level with 1-based ``index``; a :class:`~relegsim_env.errors.ReLeGSimError` naming anything else."""
    if isinstance(index, bool | np.bool_) or not isinstance(index, int | np.integer):
        raise ReLeGSimTypeError(f"level must be an integer 1..{NUM_LEVELS}, got {index!r}")
    if not 1 <= int(index) <= NUM_LEVELS:
        raise ReLeGSimError(f"level {index} is out of range: levels are 1..{NUM_LEVELS}")
    return LEVELS[int(index) - 1]
