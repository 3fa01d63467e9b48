"""Names of the fields of a sample and of a shard, and what each holds, in one place."""

from __future__ import annotations

from dataclasses import dataclass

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


@dataclass(frozen=True)
class FieldDoc:
    """What one array of a shard holds: the dataset cards' table and the published formats' types come
    from here.

    Args:
        dtype: the numpy dtype name of the stored array ("str" for text).
        shape: the shape of one sample's value (of the whole shard's for a per-shard constant), e.g.
            ("V", 3); () for a scalar.
        per_shard: one array for the shard (the template's keypoints and faces), not one per sample.
        meaning: what the values are, with units.
    """

    dtype: str
    shape: tuple[str | int, ...]
    per_shard: bool
    meaning: str


FIELDS: dict[str, FieldDoc] = {
    VERTICES: FieldDoc("float32", ("V", 3), False,
                       "final cloth vertices, metres, world frame (z up, table at z = 0)"),
    SEED: FieldDoc("int64", (), False, "the sample's seed (a function of the base seed, tier and sample index only)"),
    ATTEMPTS: FieldDoc("int64", (), False,
                       "draws it took to get a sound cloth (broken ones are redrawn, never written)"),
    ACTIONS: FieldDoc("str", (), False,
                      "JSON list of what was done: initial yaw, then each action's drawn parameters"),
    SAMPLE_INDEX: FieldDoc("int64", (), False, "index of the sample within its tier"),
    HEIGHT: FieldDoc("float16", ("H", "W"), False,
                     "height above the table of the surface seen from the top, metres; 0 off the cloth"),
    DEPTH_U8: FieldDoc("uint8", ("H", "W"), False,
                       "the authors' 8-bit encoding of the same image (background 255, flat cloth ~193)"),
    SILHOUETTE: FieldDoc("bool", ("H", "W"), False, "pixels the cloth covers"),
    CAMERA: FieldDoc("float64", (4,), False,
                     "registered camera: image centre x, y (m), pixel size on the table (m), pinhole height (m)"),
    VISIBLE: FieldDoc("bool", ("V",), False, "vertex visible from the top (paper Eq. 7)"),
    KEYPOINTS: FieldDoc("int64", (9,), True, "keypoint vertex indices (authors' order)"),
    FACES: FieldDoc("int64", ("F", 3), True, "the template's triangles"),
}
