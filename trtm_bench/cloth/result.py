"""What a batch of simulated episodes ended in (both backends return it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Status codes of an episode (the compiled kernel's and the torch path's).
STATUS_OK, STATUS_NONFINITE, STATUS_EXPLODED = 0, 1, 2


@dataclass
class SimResult:
    """What a batch of episodes ended in.

    Shapes: vertices, velocities `[B, V, 3]` (m, m/s); frames, status, max_contacts `[B]`;
    rebuilds `[B]`: how often the self-collision candidate list was rebuilt (the compiled kernel
    only; None from the torch path).
    """

    vertices: np.ndarray
    velocities: np.ndarray
    frames: np.ndarray
    status: np.ndarray
    max_contacts: np.ndarray
    rebuilds: np.ndarray | None = None

    @property
    def ok(self) -> np.ndarray:
        """`[B]` bool: the episode finished with finite, unexploded state."""
        return self.status == STATUS_OK
