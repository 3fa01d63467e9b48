"""DVC stage `calibration`: the generated set's cloths beside the authors' Blender samples, statistic by
statistic and with an energy test, on each seeded half of the Blender samples (reports/calibration/).

The Blender meshes (params `evaluate.release`, its template_square/simu/SPLIT) are written as a meshes
folder under data/calibration first; without the release the report says so and compares nothing.
"""

from __future__ import annotations

import yaml

from trtm_bench.io import atomic_write_json, atomic_write_text

OUT = "reports/calibration"

if __name__ == "__main__":
    from pathlib import Path

    from trtm_bench.gap.meshes import write_meshes_from_release
    from trtm_bench.report.calibration import FILES, run_calibration_compare

    with open("params.yaml") as fh:
        params = yaml.safe_load(fh) or {}
    release = (params.get("evaluate") or {}).get("release")
    cal = params.get("calibration") or {}
    meshes = Path("data/calibration/blender")
    if not release or not (Path(release) / "template_square" / "simu" / str(cal.get("split", "test"))).is_dir():
        note = f"The authors' release was not found at {release!r}: no Blender samples to compare with.\n"
        atomic_write_text(Path(OUT) / FILES["markdown"], "# Calibration against the authors' Blender samples\n\n" + note)
        atomic_write_json(Path(OUT) / FILES["json"], {"missing_release": release})
        raise SystemExit(0)
    write_meshes_from_release(release, meshes, split=str(cal.get("split", "test")), depth=False)
    run_calibration_compare({"ours": "data/synthetic"}, meshes, OUT, seed=int(cal.get("seed", 0)),
                            n_perm=cal.get("n_perm"), n_boot=cal.get("n_boot"))
