"""Names of the fields of a sample and of a shard, in one place."""

from __future__ import annotations

SCHEMA_VERSION = 2

# Per-sample arrays in a shard (leading dimension N = samples in the shard).
VERTICES = "vertices"          # [N, V, 3] float32, metres, world frame
SEED = "seed"                  # [N] int64, the sample's seed
ATTEMPTS = "attempts"          # [N] int64, draws until a sound cloth
ACTIONS = "actions_json"       # [N] str, JSON list of the actions drawn (initial yaw first)
SAMPLE_INDEX = "sample_index"  # [N] int64, index of the sample within its tier
HEIGHT = "height_m"            # [N, H, W] float16, metres above the table of the seen surface, 0 off-cloth
DEPTH_U8 = "depth_u8"          # [N, H, W] uint8, the authors' 8-bit encoding (background 255)
SILHOUETTE = "silhouette"      # [N, H, W] bool, pixels the cloth covers
CAMERA = "camera"              # [N, 4] float64: image centre x, y (m), pixel (m, table plane), camera height (m)
VISIBLE = "visible"            # [N, V] bool, vertex seen from the top (Eq. 7)
# Per-shard constants.
KEYPOINTS = "keypoints"        # [9] int64, keypoint vertex indices
FACES = "faces"                # [F, 3] int64, triangle indices into the vertices

SHARD_ARRAYS = (VERTICES, SEED, ATTEMPTS, ACTIONS, SAMPLE_INDEX, HEIGHT, DEPTH_U8, SILHOUETTE, CAMERA, VISIBLE,
                KEYPOINTS, FACES)
# Keys a loader adds from the arrays above.
KEYPOINTS_XYZ = "keypoints_xyz"          # [9, 3] metres
KEYPOINTS_VISIBLE = "keypoints_visible"  # [9] bool
