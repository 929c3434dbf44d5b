"""Test-wide settings: one torch thread per worker (pytest-xdist runs one worker per core) and a headless plot backend."""

import os

import torch

os.environ.setdefault("MPLBACKEND", "Agg")
torch.set_num_threads(1)
