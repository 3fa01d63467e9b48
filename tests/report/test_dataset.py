from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from trtm_bench.cloth.templates import get_template
from trtm_bench.data.generate import generate_tier
from trtm_bench.report.dataset import STATISTICS, cloth_statistics, dataset_statistics, statistics_markdown

RELEASE = Path(os.environ.get("TRTM_RELEASE_DIR", Path(__file__).resolve().parents[3] / "shared" / "trtm_release"))
needs_release = pytest.mark.skipif(not (RELEASE / "template_square").is_dir(), reason=f"no release data at {RELEASE}")


def test_statistics_of_a_flat_and_a_half_folded_cloth():
    t = get_template("template_square")
    flat = np.array(t.vertices_rest, dtype=np.float64)
    flat[:, 2] = 0.0025
    folded = flat.copy()
    right = folded[:, 0] > 1e-9
    folded[right, 0] *= -1.0
    folded[right, 2] += 0.005
    s = cloth_statistics(np.stack([flat, folded]), t)
    assert set(s) == set(STATISTICS)
    assert s["coverage"][0] > 0.95 and 0.4 < s["coverage"][1] < 0.6
    assert s["top_mm"][0] == pytest.approx(0.0) and s["top_mm"][1] == pytest.approx(5.0)
    assert np.abs(s["max_stretch"][0]) < 1e-9 and np.abs(s["max_compression"][0]) < 1e-9
    # The edges across the fold line gain the 5 mm of height: sqrt(15^2 + 5^2) / 15 - 1.
    assert s["max_stretch"][1] == pytest.approx(np.sqrt(15 ** 2 + 5 ** 2) / 15 - 1, rel=1e-6)
    assert s["median_edge_strain"][1] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="expected"):
        cloth_statistics(flat, t)


def test_dataset_statistics_per_tier_and_without_the_release(tmp_path):
    for tier in ("drag", "fold"):
        generate_tier(tier, 2, tmp_path / tier, shard_size=2, batch=2, template="smaller_square", progress=False,
                      image_size=32)
    stats = dataset_statistics(tmp_path, release=tmp_path / "no_release")
    assert list(stats["sources"]) == ["drag", "fold", "all tiers"]
    assert stats["sources"]["all tiers"]["n"] == 4
    assert 0.0 < stats["sources"]["fold"]["coverage"]["mean"] <= 1.0
    assert "no_release" in stats["blender_missing"]
    md = statistics_markdown(stats)
    assert "| fold | 2 |" in md and "left out" in md


@needs_release
def test_blender_samples_beside_a_generated_set(tmp_path):
    generate_tier("drag", 2, tmp_path / "drag", shard_size=2, batch=2, progress=False, image_size=32)
    stats = dataset_statistics(tmp_path, release=RELEASE)
    blender = stats["sources"]["authors' Blender (test)"]
    assert blender["n"] == 60
    # The authors' cloths: crumpled to under half their flat area on average, and shorter than the
    # template's rest edges almost everywhere (see data/README.md).
    assert 0.3 < blender["coverage"]["mean"] < 0.6
    assert blender["median_edge_strain"]["median"] < -0.02
    assert "blender_missing" not in stats
    json.dumps(stats)  # plain JSON types only
