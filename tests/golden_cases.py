"""Golden outputs: a seeded small-square episode and a tiny GNN forward pass, against stored arrays.

They guard against silent numerical drift: a change of the solver, the cloth defaults or the
network that moves these numbers fails `tests/test_golden.py`. When the change is meant, regenerate
the stored arrays with

    python tests/golden_cases.py

and say in the commit why they moved. The episode is a corner hang and a release onto the table
(no contacts between layers, not chaotic), so the kernel's float32 lanes give the same numbers to
well under the test's 0.05 mm on any x86-64 or arm64 processor; the network is compared to 1e-5.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).resolve().parent / "golden"


def small_square_episode() -> dict[str, np.ndarray]:
    """A 0.20 m, 11 x 11 square held at a corner, lifted 8 cm in 0.2 s, held 0.1 s, released to settle:
    end vertices `[121, 3]` (m) and velocities, frames."""
    from trtm_bench.cloth.params import ClothParams
    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.cloth.templates import square
    from trtm_bench.cloth.trajectory import FRAME_DT, GripperTrajectory

    template = square(0.20, 11, "small_square")
    sim = ClothSimulator(template, ClothParams())
    x0 = sim.rest_state(1)
    corner = int(template.corners[0])
    lift = int(round(0.2 / FRAME_DT)); hold = int(round(0.1 / FRAME_DT))
    z = np.concatenate([np.linspace(0.0, 0.08, lift), np.full(hold, 0.08)])
    pos = np.repeat(x0[0, corner][None], len(z), 0)
    pos[:, 2] += z
    traj = GripperTrajectory(pos[None, None], np.ones((1, 1, len(z)), bool), np.array([[[corner]]]),
                             settle_frames=48)
    r = sim.run(x0, traj)
    return {"vertices": r.vertices[0].astype(np.float64), "frames": r.frames.astype(np.int64)}


def tiny_gnn_forward() -> dict[str, np.ndarray]:
    """The tiny reconstruction network, initialised from seed 0, on a fixed ramp image: `[441, 3]`."""
    import torch

    from trtm_bench.model.configs import CONFIGS
    from trtm_bench.model.gnn import TemplateGNN

    cfg = CONFIGS["tiny"]
    torch.manual_seed(0)
    model = TemplateGNN(cfg).eval()
    s = cfg.image_size
    yy, xx = torch.meshgrid(torch.linspace(0, 1, s), torch.linspace(0, 1, s), indexing="ij")
    image = (0.3 + 0.4 * xx * yy + 0.1 * torch.sin(6 * xx))[None, None]
    with torch.no_grad():
        out = model(image)
    out = out[0] if isinstance(out, (tuple, list)) else out
    return {"vertices": out.reshape(-1, 3).double().numpy()}


CASES = {"small_square_episode": small_square_episode, "tiny_gnn_forward": tiny_gnn_forward}


def regenerate() -> None:
    GOLDEN.mkdir(exist_ok=True)
    for name, fn in CASES.items():
        np.savez(GOLDEN / f"{name}.npz", **fn())
        print(f"wrote {GOLDEN / name}.npz")


if __name__ == "__main__":
    regenerate()
