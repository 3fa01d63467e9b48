"""The square template's rotational symmetry: the 4 grid rotations as vertex permutations, and
re-indexing ground truths to the rotation closest to the flat template (the authors' fix for
"corner 0" being ill-defined on a square)."""

from __future__ import annotations

import numpy as np
import torch


def grid_rotations(rows: int = 21, cols: int | None = None) -> torch.Tensor:
    """Returns the vertex permutations of the 4 rotations by k x 90 degrees of a square grid.

    `mesh[:, perm[k]]` is the mesh re-indexed by a k x 90 degree rotation of the grid; perm[0] is
    the identity. Vertex index = row * cols + col.

    Shapes: -> `[4, rows * cols]` int64.
    """
    cols = rows if cols is None else cols
    if rows != cols:
        raise ValueError(f"90-degree rotations need a square grid, got {rows}x{cols}")
    idx = np.arange(rows * cols).reshape(rows, cols)
    return torch.tensor(np.stack([np.rot90(idx, k).ravel() for k in range(4)]), dtype=torch.int64)


def reindex_to_closest_rotation(gt: torch.Tensor, template_xy: torch.Tensor,
                                rotations: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Returns each ground truth re-indexed by the grid rotation closest to the flat template, and that rotation.

    Closeness: the sum over vertices of the xy distance between the re-indexed mesh and the template.

    Shapes: gt `[B, V, 3]`, template_xy `[V, 2]` (or `[V, 3]`, only xy used), rotations `[4, V]`
    -> re-indexed `[B, V, 3]`, k `[B]` int64 (the index into the rotations).
    """
    V = gt.shape[1]
    if rotations is None:
        rotations = grid_rotations(int(round(V ** 0.5)))
    rotations = rotations.to(gt.device)
    cand = gt[:, rotations]  # [B, 4, V, 3]
    dist = (cand[..., :2] - template_xy[..., :2].to(gt.dtype)).norm(dim=-1).sum(-1)  # [B, 4]
    k = dist.argmin(dim=1)
    return cand[torch.arange(gt.shape[0], device=gt.device), k], k
