"""`trtm-bench import-labels` and `trtm-bench propose-labels`: real-image keypoint labels."""

from __future__ import annotations

import argparse
import sys

from trtm_bench.cloth.templates import TEMPLATES
from trtm_bench.data.labels import FORMATS


def cmd_import_labels(args: argparse.Namespace) -> int:
    from trtm_bench.data.labels import import_labels

    report = import_labels(args.file, args.format, args.images, args.out, cloth=args.cloth,
                           by_order=args.by_order, skip_bad=args.skip_bad)
    for failure in report.skipped:
        print(f"skipped: {failure}", file=sys.stderr)
    print(f"{args.out}: {len(report.imported)} labelled images"
          + (f", {len(report.skipped)} skipped" if report.skipped else ""))
    return 0


def cmd_propose_labels(args: argparse.Namespace) -> int:
    from trtm_bench.data.labels import LabelError, infer_cloth
    from trtm_bench.data.markers import SCHEMES, propose_labels

    cloth = args.cloth or infer_cloth(args.images)
    if cloth not in SCHEMES:
        raise LabelError(args.images, None, "cloth",
                         f"no marker scheme for {cloth!r}; expected one of {sorted(SCHEMES)} (or label by hand)")
    proposals = propose_labels(args.images, args.out, cloth)
    found = sum(int(p.visible.sum()) for p in proposals)
    print(f"{args.out}: {len(proposals)} images, {found} markers found "
          f"(of {9 * len(proposals)} keypoints); check them in a labelling tool, then import-labels --format coco")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `import-labels` and `propose-labels` to the `trtm-bench` subcommands."""
    imp = sub.add_parser("import-labels",
                         help="import keypoint labels of real images (lifted to 3D) into a dataset folder")
    imp.add_argument("--format", required=True, choices=FORMATS,
                     help="coco: keypoints JSON | labelme: JSON (file or folder) | cvat: images XML | "
                          "trtm: {:06d}.real_keypoint.txt (file or folder)")
    imp.add_argument("file", help="the label file (or folder, for labelme and trtm)")
    imp.add_argument("--images", required=True, help="folder of {:06d}.real_color.png + real_depth.png")
    imp.add_argument("--out", required=True, help="dataset folder to write (labels.json + the labelled images)")
    imp.add_argument("--cloth", choices=sorted(TEMPLATES), default=None,
                     help="the cloth (default: from the images path, .../<cloth>/real/<split>)")
    imp.add_argument("--by-order", action="store_true", help="map keypoints by position, not by name")
    imp.add_argument("--skip-bad", action="store_true",
                     help="import the good images and list the bad ones (default: any bad image -> nothing written)")
    imp.set_defaults(func=cmd_import_labels)

    prop = sub.add_parser("propose-labels",
                          help="propose keypoint labels from the cloth's coloured markers (COCO JSON)")
    prop.add_argument("--images", required=True, help="folder of {:06d}.real_color.png + real_depth.png")
    prop.add_argument("--out", required=True, help="COCO keypoints JSON to write")
    prop.add_argument("--cloth", choices=sorted(TEMPLATES), default=None,
                      help="the cloth (default: from the images path)")
    prop.set_defaults(func=cmd_propose_labels)
