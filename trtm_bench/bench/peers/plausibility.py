"""The acceptance checks of the peer benchmark: a final state lies on the table, has not exploded
and, for the fold episode, is folded."""

from __future__ import annotations

from typing import Any

import numpy as np

from trtm_bench.bench.episodes import Episode
from trtm_bench.cloth.params import ClothParams
from trtm_bench.cloth.templates import ClothTemplate

# Plausibility limits (the acceptance checks of the peer benchmark).
TABLE_BAND_M = (-0.01, 0.05)       # all z within this band around the table after an episode
EDGE_RATIO_TOLERANCE = 0.20        # mean edge length within 20 % of rest
FOLD_NEAR_FRACTION = 0.20          # fold: grasped corner within 20 % of the longest side of the target


def plausibility(episode: Episode, template: ClothTemplate, final_vertices: np.ndarray,
                 params: ClothParams = ClothParams()) -> dict[str, Any]:
    """Return the acceptance metrics of a final state and whether it is plausible.

    Keys: finite, z_min, z_max, on_table (all z within TABLE_BAND_M of the table), edge_ratio (mean
    edge length over rest), not_exploded, corner_gap (xy distance of the grasped vertex to the
    opposite corner, fold only), folded, plausible.
    """
    x = np.asarray(final_vertices, dtype=np.float64)
    finite = bool(np.isfinite(x).all())
    out: dict[str, Any] = {"finite": finite}
    if not finite:
        out.update(plausible=False)
        return out
    z = x[:, 2] - params.table_height
    e = template.edges
    rest = template.vertices_rest
    ratio = float(np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1).mean()
                  / np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1).mean())
    out.update(z_min=float(z.min()), z_max=float(z.max()),
               on_table=bool(z.min() >= TABLE_BAND_M[0] and z.max() <= TABLE_BAND_M[1]),
               edge_ratio=ratio, not_exploded=bool(abs(ratio - 1.0) <= EDGE_RATIO_TOLERANCE))
    ok = out["on_table"] and out["not_exploded"]
    if episode.name == "fold":
        opposite = int(template.corners[3])
        gap = float(np.linalg.norm(x[episode.grasped_vertex, :2] - x[opposite, :2]))
        out.update(corner_gap=gap, folded=bool(gap <= FOLD_NEAR_FRACTION * template.longest_edge))
        ok = ok and out["folded"]
    out["plausible"] = bool(ok)
    return out

