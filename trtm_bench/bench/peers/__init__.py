"""Peer engines: the benchmark episodes run in pybullet, MuJoCo and Blender on the template's own mesh.

Each `run_*` function takes an `Episode` (initial state plus one gripper programme), the
`ClothTemplate` it was built from and the `ClothParams`, simulates the episode in a peer engine and
returns a `PeerResult` whose `final_vertices` are in the template's vertex order, so that the
project's simulator can be compared with its peers vertex by vertex.

Frame semantics, identical for every peer: the programme is sampled at `episode.trajectory.frame_dt`
(240 Hz). For frame t the grasped vertex is driven from the gripper position of frame t-1 to that of
frame t, linearly over the physics substeps of the frame; when `active[t]` is false the grasp is
released before frame t is simulated and the cloth then falls and settles freely. Gripper offsets
are frozen when the grasp starts (frame 0), as in `GripperTrajectory`.

The peers cannot represent every `ClothParams` field exactly (an isotropic membrane has no separate
shear stiffness, pybullet's explicit springs cap the stretch stiffness, ...). Each mapping is
computed by a `*_mapping` function, and every approximation is spelled out in `PeerResult.notes`.

The Blender peer runs out of process (`bpy` usually lives in its own virtual environment); its script
is the file `blender_cloth_script.py` of this package.

One idea per module: `common` (the result record, engine availability, input checks, substeps, vertex
matching, the shared parameter lumping), `plausibility` (the acceptance checks), one module per engine
(`pybullet_peer`, `mujoco_peer`, `blender_peer`) and the Blender script. The names below are the
package's public ones.
"""

from __future__ import annotations

from trtm_bench.bench.peers.blender_peer import (
    BLENDER_SCRIPT,
    BLENDER_SCRIPT_PATH,
    BLENDER_TIME_UNIT_S,
    blender_mapping,
    run_blender,
)
from trtm_bench.bench.peers.common import ENGINES, PeerResult, PeerUnavailableError, available_engines, match_vertices
from trtm_bench.bench.peers.mujoco_peer import MUJOCO_DEFAULT_SUBSTEPS, mujoco_mapping, run_mujoco
from trtm_bench.bench.peers.plausibility import (
    EDGE_RATIO_TOLERANCE,
    FOLD_NEAR_FRACTION,
    TABLE_BAND_M,
    plausibility,
)
from trtm_bench.bench.peers.pybullet_peer import (
    PYBULLET_BEND_MATCH_ANGLE,
    PYBULLET_STIFFNESS_CAP,
    pybullet_mapping,
    run_pybullet,
)

__all__ = [
    "BLENDER_SCRIPT",
    "BLENDER_SCRIPT_PATH",
    "BLENDER_TIME_UNIT_S",
    "EDGE_RATIO_TOLERANCE",
    "ENGINES",
    "FOLD_NEAR_FRACTION",
    "MUJOCO_DEFAULT_SUBSTEPS",
    "PYBULLET_BEND_MATCH_ANGLE",
    "PYBULLET_STIFFNESS_CAP",
    "TABLE_BAND_M",
    "PeerResult",
    "PeerUnavailableError",
    "available_engines",
    "blender_mapping",
    "match_vertices",
    "mujoco_mapping",
    "plausibility",
    "pybullet_mapping",
    "run_blender",
    "run_mujoco",
    "run_pybullet",
]
