"""IOBC for Stable-Baselines3."""
