"""modi_py.d_check: the ROC AUC against hand-computed values, and the scores of the discriminator golden model
against the official-layout reference's logits (tests/golden/discriminate_bandai_tiny.safetensors)."""
import os

import numpy as np
import pytest

from modi_py.d_check import auc, score

GOLDEN = os.path.join(os.path.dirname(__file__), "..", "..", "tests", "golden")


def test_auc_hand_computed():
    # pos {3, 1}, neg {2, 0}: pairs (3>2, 3>0, 1<2, 1>0) -> 3 of 4
    assert auc(np.array([3.0, 1.0]), np.array([2.0, 0.0])) == pytest.approx(0.75)
    assert auc(np.array([5.0, 6.0]), np.array([1.0, 2.0])) == pytest.approx(1.0)
    assert auc(np.array([1.0, 2.0]), np.array([5.0, 6.0])) == pytest.approx(0.0)
    # a tie counts half: pos {1}, neg {1, 0} -> (0.5 + 1) / 2
    assert auc(np.array([1.0]), np.array([1.0, 0.0])) == pytest.approx(0.75)


def test_score_in_groups_matches_the_reference_logits():
    from safetensors.numpy import load_file
    from modi_py import model_format as mf
    tensors, meta = mf.read_model(os.path.join(GOLDEN, "model_bandai_tiny_discriminator.safetensors"))
    g = load_file(os.path.join(GOLDEN, "discriminate_bandai_tiny.safetensors"))
    got = score(tensors, meta, g["input"][:4], group=4)
    err = np.abs(got - g["logits_first4"].reshape(-1)).max()
    print(f"d_check.score vs the official-layout reference (float64 golden): max abs {err:.2e}")
    assert err <= 1e-5
