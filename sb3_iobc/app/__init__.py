"""The application around the library: zoo configs and their checks, rl-zoo registration, train / enjoy, the
``sb3-iobc`` command and ``compare``.

This subpackage is the only code that imports env packages (through :mod:`sb3_iobc.app.envs`), rl_zoo3 and the
optional extras; ``import sb3_iobc`` never loads it.
"""
