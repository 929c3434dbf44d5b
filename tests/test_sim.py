"""The simulation: determinism, reachability, every mechanic's effect, win and loss."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from relegsim_env.core import rules
from relegsim_env.core.levels import LEVELS, get_level
from relegsim_env.core.scenario import Scenario, generate_scenario
from relegsim_env.core.sim import HIDDEN, OBSERVING, DropCommand, Simulation, UnitCommand
from relegsim_env.core.terrain import FOREST, OPEN, WATER, Terrain, TerrainParams, generate_terrain

N = 32


def make_sim(
    field: np.ndarray | None = None,
    own: list[tuple[str, tuple[int, int]]] = (("platoon", (2, 16)),),  # type: ignore[assignment]
    enemies: list[tuple[str, tuple[int, int]]] = (),  # type: ignore[assignment]
    target: tuple[int, int, int, int] = (28, 14, 30, 18),
    **level_changes: object,
) -> Simulation:
    """A hand-made scenario on a flat map (or on ``field``)."""
    field = np.full((N, N), OPEN, dtype=np.int8) if field is None else field
    level = dataclasses.replace(
        get_level(4),
        own=tuple(k for k, _ in own),
        enemies=tuple(k for k, _ in enemies),
        reinforcements=(),
        defender_mines=0,
        **level_changes,  # type: ignore[arg-type]
    )
    scenario = Scenario(level, Terrain(field), target, [c for _, c in own], [c for _, c in enemies], [], [], (1.0, 0.0))
    return Simulation(scenario, np.random.default_rng(0))


def run(sim: Simulation, steps: int, commands: list | None = None) -> None:
    if commands:
        sim.apply(commands)
    for _ in range(steps):
        sim.step()


def test_same_seed_same_scenario_and_battle() -> None:
    for level in (3, 9):
        a = generate_scenario(get_level(level), 64, np.random.default_rng(7))
        b = generate_scenario(get_level(level), 64, np.random.default_rng(7))
        assert np.array_equal(a.terrain.field, b.terrain.field) and a.own_cells == b.own_cells and a.target == b.target
        c = generate_scenario(get_level(level), 64, np.random.default_rng(8))
        assert not np.array_equal(a.terrain.field, c.terrain.field)


@pytest.mark.parametrize("size", [16, 32, 64])
def test_every_generated_scenario_is_reachable(size: int) -> None:
    for level in LEVELS:
        for seed in range(6):
            sc = generate_scenario(level, size, np.random.default_rng(seed))
            x0, y0 = sc.own_cells[0]
            reach = sc.terrain.reachable_from(x0, y0)
            tx0, ty0, tx1, ty1 = sc.target
            assert reach[ty0 : ty1 + 1, tx0 : tx1 + 1].all(), (level.index, seed)
            for x, y in sc.own_cells + sc.enemy_cells + sc.reinforcement_cells:
                assert reach[y, x], (level.index, seed, (x, y))


def test_generator_makes_the_promised_terrain() -> None:
    t = generate_terrain(
        np.random.default_rng(0), 64, TerrainParams(forest=0.3, river=True, hills=0.1), roads=[((2, 2), (60, 60))]
    )
    assert (t.field == FOREST).mean() > 0.15 and (t.field == WATER).any()
    assert t.reachable_from(2, 2)[60, 60]  # the road bridges the river


def test_units_are_views_of_the_simulation_tables() -> None:
    sim = make_sim(own=[("platoon", (2, 16)), ("recon", (3, 16))], enemies=[("company", (20, 16))])
    recon, enemy = sim.own[1], sim.enemies[0]
    assert (recon.row, recon.index, enemy.row, enemy.index) == (1, 1, 2, 0)
    assert recon.kind.name == "recon" and sim.kinds[1, rules.SENSOR] == recon.kind.sensor_range
    recon.x, recon.y = 5, 7
    enemy.strength = 10.0
    recon.waypoint = (9, 9)
    assert sim.ints[1, rules.X] == 5 and sim.ints[1, rules.Y] == 7 and recon.cell == (5, 7)
    assert sim.floats[2, rules.STRENGTH] == 10.0 and enemy.strength == 10.0
    assert recon.waypoint == (9, 9)
    recon.waypoint = None
    assert sim.ints[1, rules.WP_X] == -1 and recon.waypoint is None
    run(sim, 3, [UnitCommand(1, "move", x=12, y=7)])
    assert recon.cell == (int(sim.ints[1, rules.X]), int(sim.ints[1, rules.Y])) and recon.x > 5  # the step moved the row


def test_forest_slows_and_roads_speed_up() -> None:
    moved = {}
    for name, code in (("open", OPEN), ("forest", FOREST), ("road", 1)):
        field = np.full((N, N), code, dtype=np.int8)
        sim = make_sim(field)
        run(sim, 10, [UnitCommand(0, "move", x=30, y=16)])
        moved[name] = sim.own[0].x - 2
    assert moved["road"] > moved["open"] > moved["forest"] > 0


def test_water_blocks_ground_units() -> None:
    field = np.full((N, N), OPEN, dtype=np.int8)
    field[:, 15] = WATER
    sim = make_sim(field)
    run(sim, 60, [UnitCommand(0, "move", x=25, y=16)])
    assert sim.own[0].x < 15
    field[10, 15] = 1  # a bridge
    sim = make_sim(field)
    run(sim, 60, [UnitCommand(0, "move", x=25, y=16)])
    assert sim.own[0].cell == (25, 16)


def test_hidden_unit_is_detected_later() -> None:
    sim = make_sim(own=[("platoon", (10, 16))], enemies=[("platoon", (15, 16))])
    enemy, unit = sim.enemies[0], sim.own[0]
    assert sim._detects(enemy, unit)
    sim.apply([UnitCommand(0, "hide")])
    assert unit.posture == HIDDEN and not sim._detects(enemy, unit)


def test_observe_extends_and_scan_reveals() -> None:
    sim = make_sim(own=[("platoon", (5, 16))], enemies=[("platoon", (16, 16))], fog=True)
    sim.step()
    assert not sim.detected[0]  # 11 cells away, sensor 8
    sim.apply([UnitCommand(0, "observe")])
    sim.step()
    assert sim.own[0].posture == OBSERVING and sim.detected[0]  # 8 * 1.5 = 12
    sim = make_sim(own=[("platoon", (2, 16))], enemies=[("platoon", (16, 16))], fog=True)
    sim.step()
    assert not sim.detected[0]
    ammo = sim.own[0].ammo
    sim.apply([UnitCommand(0, "scan")])
    sim.step()
    assert sim.detected[0] and sim.own[0].ammo < ammo  # revealed at a cost


def test_attack_destroys_and_crossfire_hits_harder() -> None:
    damage = {}
    for name, cells in (("same side", [(22, 14), (22, 18)]), ("crossfire", [(26, 12), (26, 20)])):
        sim = make_sim(own=[("platoon", cells[0]), ("platoon", cells[1])], enemies=[("platoon", (26, 16))],
                       target=(25, 15, 27, 17), fog=False)  # fmt: skip
        sim.apply([UnitCommand(0, "attack", enemy=0), UnitCommand(1, "attack", enemy=0)])
        run(sim, 1)
        sim.own[0].x, sim.own[0].y = cells[0]  # hold the geometry fixed for the comparison
        sim.own[1].x, sim.own[1].y = cells[1]
        start = sim.enemies[0].strength
        run(sim, 3)
        damage[name] = start - sim.enemies[0].strength
    assert damage["crossfire"] > 1.3 * damage["same side"] > 0


def test_artillery_damages_and_uses_run_out() -> None:
    sim = make_sim(enemies=[("platoon", (20, 16))], support=(("artillery", 1),), fog=False)
    assert sim.apply([DropCommand("artillery", 20, 16)]) == 0
    run(sim, 3)
    assert sim.enemies[0].strength < sim.enemies[0].kind.strength
    assert sim.apply([DropCommand("artillery", 20, 16)]) == 1  # no use left


def test_mines_deny_an_area() -> None:
    sim = make_sim(own=[("platoon", (2, 16))], support=(("mines", 1),))
    sim.apply([DropCommand("mines", 10, 16)])
    sim.step()
    assert sim.mines[16, 10] == 1
    sim2 = make_sim(own=[("platoon", (2, 16))])
    sim2._lay_mines(10, 16, 1, 1)  # a defender minefield on the way
    run(sim2, 30, [UnitCommand(0, "move", x=20, y=16)])
    assert sim2.own[0].strength < sim2.own[0].kind.strength
    assert sim2.known_mines[16, 10] or sim2.known_mines[15:18, 9:12].any()


def test_recharge_restores_only_out_of_contact() -> None:
    sim = make_sim(own=[("platoon", (2, 16))])
    sim.own[0].ammo = 5.0
    run(sim, 3, [UnitCommand(0, "recharge")])
    assert sim.own[0].ammo > 5.0
    sim = make_sim(own=[("platoon", (10, 16))], enemies=[("platoon", (13, 16))], fog=False)
    sim.own[0].ammo = 5.0
    sim.own[0].last_hit = 0
    sim.apply([UnitCommand(0, "recharge")])
    ammo_before = sim.own[0].ammo
    sim.step()
    assert sim.own[0].ammo <= ammo_before  # in contact: no resupply (it may even fire back)


def test_flanking_moves_go_to_opposite_sides() -> None:
    sim = make_sim(own=[("platoon", (4, 14)), ("platoon", (4, 18))], enemies=[("platoon", (20, 16))], fog=False)
    left = sim.flank_point(sim.own[0], (20, 16), "left")
    right = sim.flank_point(sim.own[1], (20, 16), "right")
    assert left[1] < 16 < right[1]  # moving east, left is north (smaller y)


def test_win_and_loss_rules() -> None:
    sim = make_sim(own=[("platoon", (27, 16))], win_rule="all")
    run(sim, 5, [UnitCommand(0, "move", x=29, y=16)])
    assert sim.outcome == "win"
    sim = make_sim(own=[("platoon", (27, 16))], enemies=[("platoon", (29, 16))], win_rule="hold", hold_steps=3)
    sim.own[0].x, sim.own[0].y = 28, 16
    sim.enemies[0].alive = False
    run(sim, 2)
    assert sim.outcome is None  # held for 2 < 3 steps
    run(sim, 1)
    assert sim.outcome == "win"
    sim = make_sim(max_steps=5)
    run(sim, 5)
    assert sim.outcome == "loss"  # time out
    sim = make_sim()
    sim.own[0].alive = False
    sim.step()
    assert sim.outcome == "loss"  # force destroyed
