"""The simulation core: terrain, the level and unit tables, scenario generation and the battle."""
