"""DVC stage `import_real`: the release's real images with keypoint labels, into `data/real/<cloth>/`.

For each cloth of `import_real.cloths`: if a person-checked COCO file
`<import_real.checked_labels>/<cloth>.json` exists, it is imported; otherwise the coloured
markers are detected and their proposals (`data/real/proposals/<cloth>.json`, COCO, for a person to
check in a labelling tool and save as the checked file) are imported. Cloths without a marker
scheme and without a checked file are reported as unlabelled. A summary goes to
`reports/import_real.json`.
"""

from __future__ import annotations

import logging
from pathlib import Path

from trtm_bench.config import load_params
from trtm_bench.data.labels import import_labels, load_labels
from trtm_bench.data.markers import SCHEMES, propose_labels
from trtm_bench.errors import run_script
from trtm_bench.io import atomic_write_json

OUT = Path("data/real")


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    section = load_params().import_real
    release, split, checked = Path(section.release), section.split, Path(section.checked_labels)
    summary: dict[str, dict] = {}
    OUT.mkdir(parents=True, exist_ok=True)
    for cloth in section.cloths:
        images = release / cloth / "real" / split
        if not images.is_dir():
            summary[cloth] = {"source": None, "images": 0, "keypoints_visible": 0,
                              "note": f"{images}: not found (import_real.release)"}
            continue
        checked_file = checked / f"{cloth}.json"
        if checked_file.is_file():
            label_file, source = checked_file, "checked"
        elif cloth in SCHEMES:
            label_file, source = OUT / "proposals" / f"{cloth}.json", "markers"
            propose_labels(images, label_file, cloth)
        else:
            summary[cloth] = {"source": None, "images": 0, "keypoints_visible": 0,
                              "note": "no marker scheme and no checked labels"}
            continue
        report = import_labels(label_file, "coco", images, OUT / cloth, cloth=cloth)
        labels = load_labels(OUT / cloth)
        summary[cloth] = {"source": source, "label_file": str(label_file), "images": len(labels),
                          "keypoints_visible": int(labels.visible.sum()),
                          "keypoints_visible_per_image": [int(v) for v in labels.visible.sum(axis=1)],
                          "skipped": len(report.skipped)}
    Path("reports").mkdir(exist_ok=True)
    atomic_write_json("reports/import_real.json", summary)


if __name__ == "__main__":
    run_script(main)
