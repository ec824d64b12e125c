"""Shared pytest setup: one torch thread (the test machine has 2 cores shared with training), repo paths."""

import os

import pytest

try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # the hierarchy/rng tests need no torch
    torch = None

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
GOLDEN = os.path.join(REPO, "tests", "golden")


@pytest.fixture
def golden_dir():
    """tests/golden of the repository."""
    return GOLDEN
