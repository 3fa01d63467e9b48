"""Names of the fields of a sample and of a shard, in one place."""

from __future__ import annotations

SCHEMA_VERSION = 1

# Per-sample arrays in a shard (leading dimension N = samples in the shard).
VERTICES = "vertices"          # [N, V, 3] float32, metres, world frame
SEED = "seed"                  # [N] int64, the sample's seed
ATTEMPTS = "attempts"          # [N] int64, draws until a sound cloth
ACTIONS = "actions_json"       # [N] str, JSON list of the actions drawn (initial yaw first)
SAMPLE_INDEX = "sample_index"  # [N] int64, index of the sample within its tier
# Per-shard constants.
KEYPOINTS = "keypoints"        # [9] int64, keypoint vertex indices
FACES = "faces"                # [F, 3] int64, triangle indices into the vertices

SHARD_ARRAYS = (VERTICES, SEED, ATTEMPTS, ACTIONS, SAMPLE_INDEX, KEYPOINTS, FACES)
