"""Shared pytest setup: one torch thread (the test machine has 2 cores shared with training), repo paths."""

import os
import shutil
import subprocess
import sys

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


def run_importer_standalone(tmp_path, *args, env_extra=None):
    """Run a copy of import_official.py from a temp dir without modi_py on the path (as the Rust CLI does)."""
    work = tmp_path / "cli"
    work.mkdir(exist_ok=True)
    shutil.copy(os.path.join(REPO, "python", "modi_py", "import_official.py"), work / "import_official.py")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "import_official.py", *args], cwd=work, env=env,
                          capture_output=True, text=True, timeout=300)
