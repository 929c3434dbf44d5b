"""Runnable examples of sb3-iobc on other envs (each script's ``main`` is run at a tiny budget by tests/test_examples.py)."""
