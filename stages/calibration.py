"""DVC stage `calibration`: the generated set's cloths beside the authors' Blender samples, statistic by
statistic and with an energy test, on each seeded half of the Blender samples (reports/calibration/).

The Blender meshes (params `evaluate.release`, its template_square/simu/SPLIT) are written as a meshes
folder under data/calibration first; without the release the report says so and compares nothing.
"""

from __future__ import annotations

from pathlib import Path

from trtm_bench.config import load_params
from trtm_bench.errors import run_script
from trtm_bench.io import atomic_write_json, atomic_write_text

OUT = "reports/calibration"


def main() -> None:
    from trtm_bench.gap.meshes import write_meshes_from_release
    from trtm_bench.report.calibration import FILES, run_calibration_compare

    params = load_params()
    release, cal = params.evaluate.release, params.calibration
    meshes = Path("data/calibration/blender")
    if not release or not (Path(release) / "template_square" / "simu" / cal.split).is_dir():
        note = f"The authors' release was not found at {release!r}: no Blender samples to compare with.\n"
        atomic_write_text(Path(OUT) / FILES["markdown"], "# Calibration against the authors' Blender samples\n\n" + note)
        atomic_write_json(Path(OUT) / FILES["json"], {"missing_release": release})
        return
    write_meshes_from_release(release, meshes, split=cal.split, depth=False)
    run_calibration_compare({"ours": "data/synthetic"}, meshes, OUT, seed=cal.seed, n_perm=cal.n_perm,
                            n_boot=cal.n_boot)


if __name__ == "__main__":
    run_script(main)
