"""`trtm-bench report compare`: two evaluations side by side, paired only on the same fixed images."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trtm_bench.cli import main
from trtm_bench.report.compare import CompareError, compare, is_fixed, read_evaluation, write_comparison


def _evaluation(real: list[float], simu: list[float], sha: str) -> dict:
    def source(origin: str, prefix: str, values: list[float]) -> dict:
        return {"origin": origin, "samples": [{"id": f"{prefix}/{i:06d}", "L_sil": v, "L_vtx_p": None}
                                              for i, v in enumerate(values)]}
    return {"checkpoint": {"sha256": sha}, "sources": {
        "T_real": source("../shared/trtm_release/template_square/real/test", "template_square/real/test", real),
        "T_simu": source("data/synthetic (split test)", "drag", simu)}}


def test_fixed_images_are_paired_and_generated_ones_are_not():
    rng = np.random.default_rng(0)
    base = rng.uniform(10, 40, 10)
    before = _evaluation(list(base), [5.0, 6.0, 7.0], "a" * 64)
    after = _evaluation(list(base - 2.0 + rng.normal(0, 0.01, 10)), [1.0, 2.0, 3.0, 4.0], "b" * 64)
    rows = {r["source"]: r for r in compare(before, after)}
    real, simu = rows["T_real"], rows["T_simu"]
    assert real["paired"] and not simu["paired"]
    # paired: the per-image shift of -2 is found with a tight interval although the images spread by 30
    assert real["difference"] == pytest.approx(-2.0, abs=0.02) and real["ci_high"] < -1.9 and real["excludes_zero"]
    # unpaired: difference of means over each set's own samples (4 against 3)
    assert simu["difference"] == pytest.approx(2.5 - 6.0) and (simu["n_before"], simu["n_after"]) == (3, 4)
    assert all(r["metric"] == "L_sil" for r in rows.values())  # a metric without values is left out
    assert is_fixed("../shared/x") and not is_fixed("data/synthetic (split test)")


def test_command_writes_markdown_and_json(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_evaluation([30.0, 20.0], [5.0], "a" * 64)))
    b.write_text(json.dumps(_evaluation([25.0, 18.0], [4.0], "b" * 64)))
    assert main(["report", "compare", str(a), str(b), "--out", str(tmp_path / "cmp"), "--before-label", "old",
                 "--after-label", "new"]) == 0
    md = (tmp_path / "cmp.md").read_text()
    assert "| T_real | L_sil | % | 25 | 21.5 | -3.5 " in md and "paired" in md and "aaaaaaaaaaaa" in md
    rows = json.loads((tmp_path / "cmp.json").read_text())["rows"]
    assert [r["source"] for r in rows] == ["T_real", "T_simu"]


def test_a_file_that_is_not_an_evaluation_is_named(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"sources": {"T_real": {"samples": "x"}}}))
    with pytest.raises(CompareError, match=r"bad.json: field sources.T_real.samples"):
        read_evaluation(bad)
    (tmp_path / "list.json").write_text("[]")
    with pytest.raises(CompareError, match="field sources"):
        write_comparison(tmp_path / "list.json", bad, tmp_path / "out")
    assert not list(tmp_path.glob("out*"))
