"""The golden outputs of `tests/golden_cases.py` (regenerate there when a change is meant)."""

from __future__ import annotations

import numpy as np
import pytest

from golden_cases import GOLDEN, small_square_episode, tiny_gnn_forward


def _stored(name: str) -> dict[str, np.ndarray]:
    with np.load(GOLDEN / f"{name}.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_small_square_episode_matches_its_golden_output():
    got, want = small_square_episode(), _stored("small_square_episode")
    assert got["frames"].tolist() == want["frames"].tolist()
    np.testing.assert_allclose(got["vertices"], want["vertices"], rtol=0, atol=5e-5)


def test_tiny_gnn_forward_matches_its_golden_output():
    pytest.importorskip("torch")
    got, want = tiny_gnn_forward(), _stored("tiny_gnn_forward")
    np.testing.assert_allclose(got["vertices"], want["vertices"], rtol=1e-5, atol=1e-6)
