from __future__ import annotations

import numpy as np
import pytest
import torch

from trtm_bench.bench.episodes import drop_episode, fold_episode
from trtm_bench.cloth.health import count_crossings
from trtm_bench.cloth.params import ClothParams, StepParams
from trtm_bench.cloth.simulator import ClothSimulator

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("crease", [0.0, 1.0])
def test_torch_path_matches_kernel_without_contact(small_square, device, crease):
    step = StepParams(self_collision=False)
    params = ClothParams(crease=crease)
    ep = drop_episode(small_square, height=0.2, hold_s=0.2, settle_s=0.2)
    kernel = ClothSimulator(small_square, params, step=step).run(ep.initial_vertices[None], ep.trajectory)
    sliced = ClothSimulator(small_square, params, step=step, device=device, backend="torch").run(
        ep.initial_vertices[None], ep.trajectory)
    # The kernel's lanes are float32; the torch path is float64 on the CPU and float32 on CUDA, where the
    # two round differently: the same solver to float32's precision over a 0.6 s drop (7.5e-5 m seen on the CPU).
    tol = 5e-4 if device == "cpu" else 1e-3
    assert np.abs(kernel.vertices - sliced.vertices).max() < tol
    assert (kernel.frames == sliced.frames).all() and (kernel.status == sliced.status).all()


@pytest.mark.parametrize("device", DEVICES)
def test_torch_path_agrees_with_kernel_in_contact(small_square, device):
    # A guided fold, not a free crumple: contact order must not change the outcome of a
    # well-posed episode (a drop is chaotic, and any two solvers part ways there).
    ep = fold_episode(small_square, move_s=0.6, settle_s=0.3)
    kernel = ClothSimulator(small_square).run(ep.initial_vertices[None], ep.trajectory)
    sliced = ClothSimulator(small_square, device=device, backend="torch").run(ep.initial_vertices[None], ep.trajectory)
    # contacts are solved in another order (Jacobi vs Gauss-Seidel): same physics, not the same bits
    assert np.abs(kernel.vertices - sliced.vertices).max() < 0.02
    assert count_crossings(sliced.vertices[0], small_square.faces) == 0
    assert sliced.ok.all()


def test_kernel_refuses_a_gpu():
    from trtm_bench.cloth.templates import square

    with pytest.raises(ValueError, match="CPU only"):
        ClothSimulator(square(), device="cuda", backend="kernel")
