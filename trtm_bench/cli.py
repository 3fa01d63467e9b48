"""The `trtm-bench` command line."""

from __future__ import annotations

import argparse
import importlib
import logging
import math
import sys


def _ints(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def _checked(cast, ok, expected: str):
    """An argparse type: `cast(text)` when `ok` holds for it, else an error saying `expected`."""
    def parse(text: str):
        try:
            value = cast(text)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value
    return parse


_count = _checked(int, lambda v: v >= 0, "an integer >= 0")  # a number of samples
_positive = _checked(int, lambda v: v >= 1, "an integer >= 1")  # a size, a batch, a number of epochs
_rate = _checked(float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")  # a learning rate


def _words(text: str) -> tuple[str, ...]:
    return tuple(v for v in text.split(",") if v)


def _bench(args: argparse.Namespace, module: str, **kwargs) -> int:
    """Run `trtm_bench.bench.<module>.run_bench`, write its JSON report, print its table."""
    import importlib

    from trtm_bench.io import atomic_write_json

    bench = importlib.import_module(f"trtm_bench.bench.{module}")
    report = bench.run_bench(**kwargs)
    if args.json:
        atomic_write_json(args.json, report)
    print(bench.format_table(report))
    return 0


def cmd_bench_sim(args: argparse.Namespace) -> int:
    return _bench(args, "sim", batches=args.batch, episodes=args.episodes, peers=args.peers,
                  blender_python=args.blender_python, device=args.device)


def _job(text: str) -> tuple[int, int]:
    try:
        i, k = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/K (e.g. 0/4), got {text!r}") from None
    if not 0 <= i < k:
        raise argparse.ArgumentTypeError(f"expected 0 <= I < K, got {text!r}")
    return i, k


def cmd_generate(args: argparse.Namespace) -> int:
    from trtm_bench.data.generate import generate_tier
    from trtm_bench.gap.extend import generation_model

    from trtm_bench.cloth.params import DEFAULT_CLOTH_MODEL
    from trtm_bench.cloth.tiers import tier_ranges

    # the default cloth model unless a parameter file or an extension says otherwise
    named = args.cloth_model or (None if args.cloth_params or args.extension else DEFAULT_CLOTH_MODEL)
    model = generation_model(args.cloth_params, args.extension, named)
    manifest = generate_tier(args.tier, args.count, args.out, seed=args.seed, shard_size=args.shard_size,
                             batch=args.batch, template=args.template, **model, job=args.shard,
                             ranges=tier_ranges(args.tier_ranges),
                             device=args.device, executor=args.executor, ray_address=args.ray_address,
                             ray_workers=args.ray_workers, image_size=args.image_size)
    print(f"{args.out}: {manifest['samples']} samples in {len(manifest['shards'])} shards")
    return 0


def cmd_bench_generate(args: argparse.Namespace) -> int:
    from trtm_bench.cloth.params import DEFAULT_CLOTH_MODEL
    from trtm_bench.cloth.tiers import DEFAULT_TIER_RANGES
    from trtm_bench.errors import InputError

    baseline = None
    if args.baseline != "none":
        parts = args.baseline.split(":")
        if len(parts) != 2:
            raise InputError(f"--baseline: expected MODEL:RANGES (e.g. symmetric:paper) or none, got {args.baseline!r}")
        baseline = (parts[0], parts[1])
    return _bench(args, "generate", batch=args.batch, samples=args.samples, image_size=args.image_size,
                  device=args.device, breakdown=args.breakdown, one_lane=not args.no_one_lane,
                  profile_batches=not args.no_profile_batches, model=args.cloth_model or DEFAULT_CLOTH_MODEL,
                  ranges=args.tier_ranges or DEFAULT_TIER_RANGES, baseline=baseline)


def cmd_export(args: argparse.Namespace) -> int:
    from trtm_bench.data.export import export_trtm

    n = export_trtm(args.src, args.out, cloth=args.cloth, split=args.split, image_size=args.image_size)
    print(f"{args.out}: {n} samples in the authors' layout")
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    from trtm_bench.report.dataset import statistics_markdown, write_statistics

    stats = write_statistics(args.src, args.json, args.md, release=args.release, split=args.split)
    print(statistics_markdown(stats), end="")
    return 0


def cmd_bench_model(args: argparse.Namespace) -> int:
    return _bench(args, "model", configs=args.configs, batches=args.batch, reps=args.reps, device=args.device)


def cmd_bench_losses(args: argparse.Namespace) -> int:
    return _bench(args, "losses", points=args.points, reps=args.reps)


def cmd_train(args: argparse.Namespace) -> int:
    import dataclasses

    from trtm_bench.model.configs import CONFIGS
    from trtm_bench.model.train import TrainConfig, train

    cfg = TrainConfig(epochs=args.epochs, batch_size=args.batch, lr=args.lr, seed=args.seed,
                      augment=not args.no_train_aug, noise=None if args.no_noise else "two_scale")
    model_cfg = dataclasses.replace(CONFIGS[args.model], attention=not args.no_attention)
    metrics = train(args.data, args.out, model_cfg, cfg, device=args.device)
    print(f"{args.out}: epoch {metrics.get('epoch')}, best val vertex L1 {metrics.get('best_val_vertex_l1'):.4f}")
    return 0


def cmd_ablation(args: argparse.Namespace) -> int:
    from trtm_bench.model.configs import CONFIGS
    from trtm_bench.eval.ablation import REFERENCE, run
    from trtm_bench.model.train import TrainConfig
    from trtm_bench.model.tune import TuneConfig

    variant = args.variant or REFERENCE
    cfg = TrainConfig(epochs=args.epochs, batch_size=args.batch, lr=args.lr, seed=args.seed)
    out = args.out or f"data/models/ablation/{variant}"
    result = args.result or f"data/eval/{variant}.json"
    record = run(variant, out, result, data=args.data, reference=args.reference,
                 model_cfg=CONFIGS[args.model], train_cfg=cfg, release=args.release,
                 labels=args.labels, tune_cfg=TuneConfig(steps=args.tune_steps, seed=args.seed),
                 tune_epochs=args.tune_epochs, eval_limit=args.limit)
    for name, src in record["sources"].items():
        cells = ", ".join(f"{k} {v['mean']:.2f}" for k, v in src["metrics"].items() if v["mean"] is not None)
        print(f"{variant} {name}: {cells or src.get('missing') or 'no metric'}")
    print(f"{result}")
    return 0


def cmd_reconstruct(args: argparse.Namespace) -> int:
    from trtm_bench.model.reconstruct import reconstruct

    n = reconstruct(args.input, args.checkpoint, args.out, test_rotations=1 if args.no_test_aug else 8)
    print(f"{args.out}: {n} meshes")
    return 0


# Packages that add their own verbs (each module has `register(subparsers)`).
_COMMANDS = (
    "trtm_bench.data.labels_cli",     # import-labels, propose-labels
    "trtm_bench.data.publish_cli",    # publish, card
    "trtm_bench.manip.cli",           # trial dual-arm | single-arm
    "trtm_bench.robot.cli",           # robot urdf | check
    "trtm_bench.log.cli",             # view, episodes
    "trtm_bench.eval.cli",            # evaluate
    "trtm_bench.report.cli",          # report tables
    "trtm_bench.gap.cli",             # gap
    "trtm_bench.report.calibration_cli",  # calibrate compare | release-meshes
    "trtm_bench.report.model_card_cli",   # export-model
    "trtm_bench.report.fig5_cli",     # trial fig5 (after manip.cli, which adds `trial`)
)


# One example a verb, shown under its --help (verbs that set their own epilog keep it).
_RELEASE = "../shared/trtm_release"  # where the examples find the authors' release
EXAMPLES = {
    "stats": "trtm-bench stats data/synthetic --release ../shared/trtm_release --md reports/dataset_stats.md",
    "export": "trtm-bench export --format trtm data/synthetic/drop out/trtm --cloth template_square --split train",
    "import-labels": f"trtm-bench import-labels --format coco labels/real/template_square.json "
                     f"--images {_RELEASE}/template_square/real/test --out data/real/template_square",
    "propose-labels": f"trtm-bench propose-labels --images {_RELEASE}/template_square/real/test --out proposals.json",
    "publish": "trtm-bench publish data/synthetic data/published",
    "card": "trtm-bench card --out data/README.md",
    "trial querying": "trtm-bench trial querying --out data/manip/querying.json",
    "trial train": "trtm-bench trial train --baseline value-net --samples 256 --epochs 40 --out data/manip/baselines/value_net.pt",
    "trial dual-arm": "trtm-bench trial dual-arm --target triangle --count 20 --out data/trials/dual_arm/triangle/gt",
    "trial single-arm": "trtm-bench trial single-arm --policy ours --count 20 --out data/trials/single_arm/ours",
    "trial fig5": "trtm-bench trial fig5 --trials data/trials --out reports/fig5.png --csv reports/fig5.csv",
    "robot urdf": "trtm-bench robot urdf --out yumi.urdf",
    "robot check": "trtm-bench robot check --trials 20 --json reports/robot_check.json",
    "robot place": "trtm-bench robot place --x=-0.45,-0.40 --trials 30",
    "view": "trtm-bench view data/trials/dual_arm/flat/gt/episodes/drag/00000",
    "episodes": "trtm-bench episodes data/trials --csv episodes.csv",
    "evaluate": f"trtm-bench evaluate --checkpoint data/models/reconstruction/best.pt --variant synthetic_trained "
                f"--synthetic data/synthetic --release {_RELEASE} --labels data/real --out data/eval/synthetic_trained.json",
    "report tables": "trtm-bench report tables --results data/eval --out reports",
    "calibrate compare": "trtm-bench calibrate compare data/synthetic --measured data/calibration/blender "
                         "--out reports/calibration",
    "calibrate release-meshes": f"trtm-bench calibrate release-meshes {_RELEASE} data/calibration/blender",
    "export-model": "trtm-bench export-model data/models/reconstruction/best.pt model --eval data/eval/synthetic_trained.json",
    "bench sim": "trtm-bench bench sim --json reports/bench_sim.json",
    "bench generate": "trtm-bench bench generate --samples 32 --batch 32 --json reports/bench_generate.json",
    "bench model": "trtm-bench bench model --configs cpu,paper --json reports/bench_model.json",
    "bench losses": "trtm-bench bench losses --json reports/bench_losses.json",
}


def verb_parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(verb path, parser) of every leaf verb under `parser`, e.g. (("trial", "dual-arm"), ...)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, p in subs[0].choices.items():
        yield from verb_parsers(p, path + (name,))


def build_parser() -> argparse.ArgumentParser:
    from trtm_bench.cloth.templates import TEMPLATES

    parser = argparse.ArgumentParser(prog="trtm-bench", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log at INFO level, and show the traceback of a bad-input error")
    sub = parser.add_subparsers(dest="command", required=True)

    gen = sub.add_parser("generate", help="simulate one tier of crumpled cloths into checksummed shards",
                         epilog="example: trtm-bench generate --tier fold --count 2000 --out data/synthetic/fold "
                                "--shard-size 250 --batch 250")
    gen.add_argument("--tier", required=True, choices=("drag", "fold", "drop"),
                     help="one-time drag, two folds or one-time drop (the paper's three tiers)")
    gen.add_argument("--count", type=_count, required=True, help="samples of the tier")
    gen.add_argument("--out", required=True, help="tier folder for the shards and manifest.json (resumed)")
    gen.add_argument("--seed", type=int, default=0, help="base seed; each sample's own seed follows from it (default: 0)")
    gen.add_argument("--shard", type=_job, default=(0, 1),
                     help="I/K: make only shards with index %% K == I, for K jobs (default: 0/1, all)")
    gen.add_argument("--shard-size", type=_positive, default=64, help="samples a shard (default: 64)")
    gen.add_argument("--batch", type=_positive, default=32,
                     help="cloths simulated together; the bytes do not depend on it (default: 32)")
    gen.add_argument("--template", choices=sorted(TEMPLATES), default="template_square",
                     help="the cloth (default: template_square, 0.3 m x 0.3 m, 21 x 21 vertices)")
    gen.add_argument("--cloth-params", help="YAML file of ClothParams fields (instead of the named cloth model)")
    gen.add_argument("--cloth-model", default=None, metavar="NAME",
                     help="a named cloth model of cloth/params.py CLOTH_MODELS (default: blender_crease, calibrated "
                          "towards the authors' Blender samples, unless --cloth-params or --extension is given; "
                          "blender_fit: the same without its edges' crease; symmetric: the ClothParams defaults, the "
                          "model of every set made before the calibration)")
    gen.add_argument("--tier-ranges", default="blender_fit", metavar="NAME",
                     help="named action ranges of cloth/tiers.py TIER_RANGES (default: blender_fit, fitted beside "
                          "the blender_fit cloth model, also that of blender_crease; paper: our first reading of the "
                          "paper's Sec. III-A)")
    gen.add_argument("--extension", help="extension.yaml of `trtm-bench gap`: its cloth parameters, gripper slip "
                                         "and sensor calibration (instead of --cloth-params)")
    gen.add_argument("--device", default="cpu", help="simulator device: cpu (the kernel) or cuda (default: cpu)")
    gen.add_argument("--image-size", type=_positive, default=224,
                     help="side of the registered depth images, px (default: 224, the network's input)")
    gen.add_argument("--executor", choices=("local", "ray"), default="local",
                     help="ray: shards as Ray tasks (local Ray, or --ray-address for a cluster; default: local)")
    gen.add_argument("--ray-address", default=None, help="address of a Ray cluster (default: a local Ray)")
    gen.add_argument("--ray-workers", type=_positive, default=None, help="CPUs of a local Ray (default: all)")
    gen.set_defaults(func=cmd_generate)

    st = sub.add_parser("stats", help="shape statistics of a generated set (coverage, heights, edge strain), "
                                      "beside the authors' Blender samples")
    st.add_argument("src", help="a generated tier folder or a folder of tiers")
    st.add_argument("--release", default=None, help="the authors' release folder (its template_square/simu/SPLIT)")
    st.add_argument("--split", default="test", help="the release's split of Blender samples (default: test)")
    st.add_argument("--json", default=None, help="also write the statistics here as JSON")
    st.add_argument("--md", default=None, help="also write the table here as markdown")
    st.set_defaults(func=cmd_stats)

    exp = sub.add_parser("export", help="write generated samples in another layout")
    exp.add_argument("--format", choices=("trtm",), default="trtm", help="trtm: the authors' release layout")
    exp.add_argument("src", help="a generated tier folder or a folder of tiers")
    exp.add_argument("out", help="folder of the authors' layout (<cloth>/simu/<split>/...)")
    exp.add_argument("--cloth", default="template_square", help="cloth folder name (default: template_square)")
    exp.add_argument("--split", default="train", help="split folder name (default: train)")
    exp.add_argument("--image-size", type=_positive, default=552,
                     help="side of the written depth PNGs, px (default: 552, the release's Blender images)")
    exp.set_defaults(func=cmd_export)

    tr = sub.add_parser("train", help="train the reconstruction GNN (resumes from OUT/last.pt)",
                        epilog="example: trtm-bench train --data data/synthetic --out data/models/reconstruction "
                               "--model cpu --epochs 14 --lr 1e-3")
    tr.add_argument("--data", default="data/synthetic",
                    help="a generated tier folder or a folder of tiers (default: data/synthetic)")
    tr.add_argument("--out", default="data/models/reconstruction",
                    help="run folder: best.pt, last.pt, history.csv (default: data/models/reconstruction)")
    tr.add_argument("--model", "--profile", dest="model", choices=("tiny", "cpu", "paper"), default="cpu",
                    help="the network's preset of model/configs.py (default cpu; --profile is its older name)")
    tr.add_argument("--epochs", type=_positive, default=30, help="passes over the training split (default: 30)")
    tr.add_argument("--batch", type=_positive, default=32, help="samples a step (default: 32)")
    tr.add_argument("--lr", type=_rate, default=1e-4, help="Adam step size (default: 1e-4, the authors')")
    tr.add_argument("--seed", type=int, default=0, help="seeds the initialisation and the sample order (default: 0)")
    tr.add_argument("--no-train-aug", action="store_true", help="no random quarter turns")
    tr.add_argument("--no-noise", action="store_true", help="no sensor noise on the training images")
    tr.add_argument("--no-attention", action="store_true", help="vanilla mean instead of learned attention (Eq. 4)")
    tr.add_argument("--device", default="cpu", help="cpu or cuda; under torchrun each process takes cuda:LOCAL_RANK")
    tr.set_defaults(func=cmd_train)

    ab = sub.add_parser("ablation", help="one Table 2 variant: prepare its model and evaluate it",
                        epilog="example: trtm-bench ablation --no-attention --model cpu --epochs 14 --lr 1e-3 "
                               "--release ../shared/trtm_release --labels data/real")
    which = ab.add_mutually_exclusive_group()
    for flag, key, what in (("--no-attention", "no_attention", "retrain with the mean instead of Eq. 4's attention"),
                            ("--no-train-aug", "no_train_aug", "retrain without rotations and sensor noise"),
                            ("--no-test-aug", "no_test_aug", "the reference without 8-rotation test-time selection"),
                            ("--tune-train", "tune_training", "fine-tune the reference on the real images (no labels)"),
                            ("--tune-opt", "tune_optimising", "refine each prediction against its own image")):
        which.add_argument(flag, dest="variant", action="store_const", const=key, help=f"variant {key}: {what}")
    ab.add_argument("--data", default="data/synthetic",
                    help="generated set to retrain on and evaluate (default: data/synthetic)")
    ab.add_argument("--reference", default="data/models/reconstruction", help="the synthetic-trained run (best.pt)")
    ab.add_argument("--release", default=None, help="TRTM release root (real images; needed by --tune-train)")
    ab.add_argument("--labels", default=None, help="imported keypoint labels of the real images")
    ab.add_argument("--out", default=None, help="model folder (default data/models/ablation/VARIANT)")
    ab.add_argument("--result", default=None, help="evaluation JSON (default data/eval/VARIANT.json)")
    ab.add_argument("--model", "--profile", dest="model", choices=("tiny", "cpu", "paper"), default="cpu",
                    help="the network's preset of model/configs.py (default cpu; --profile is its older name)")
    ab.add_argument("--epochs", type=_positive, default=30, help="epochs of a retrained variant (default: 30)")
    ab.add_argument("--batch", type=_positive, default=32, help="samples a training step (default: 32)")
    ab.add_argument("--lr", type=_rate, default=1e-4, help="Adam step size of a retrained variant (default: 1e-4)")
    ab.add_argument("--seed", type=int, default=0, help="seeds training and tuning (default: 0)")
    ab.add_argument("--tune-steps", type=_positive, default=100, help="steps of tuning by optimising (default: 100)")
    ab.add_argument("--tune-epochs", type=_positive, default=10, help="epochs of tuning by training (default: 10)")
    ab.add_argument("--limit", type=_positive, default=None,
                    help="evaluate at most N samples per source (default: all)")
    ab.set_defaults(func=cmd_ablation)

    rec = sub.add_parser("reconstruct", help="meshes from depth images (a PNG or a folder of *depth.png)",
                         epilog="example: trtm-bench reconstruct ../shared/trtm_release/template_square/real/test "
                                "--checkpoint data/models/reconstruction/best.pt --out meshes")
    rec.add_argument("input", help="a depth PNG, or a folder searched for *depth.png (its tree is mirrored)")
    rec.add_argument("--checkpoint", required=True,
                     help="the network: a best.pt of `trtm-bench train`, or a model folder of `trtm-bench "
                          "export-model` (or its model.safetensors)")
    rec.add_argument("--out", required=True, help="folder for each image's mesh (.obj) and the authors' .txt (x y z visible, template units), "
                          "written whole or not at all")
    rec.add_argument("--no-test-aug", action="store_true",
                     help="no 8-rotation test-time selection (default: the authors' selection)")
    rec.set_defaults(func=cmd_reconstruct)

    for module in _COMMANDS:
        importlib.import_module(module).register(sub)

    bench = sub.add_parser("bench", help="benchmarks, side by side with peers")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    b_sim = bench_sub.add_parser("sim", help="simulator episodes/s vs pybullet, MuJoCo, Blender")
    b_sim.add_argument("--json", help="write the full report here")
    b_sim.add_argument("--batch", type=_ints, default=(1, 64, 512), help="batch sizes (default 1,64,512)")
    b_sim.add_argument("--episodes", type=_words, default=("drop", "fold"),
                       help="episodes run in every engine, comma-separated (default: drop,fold)")
    b_sim.add_argument("--peers", type=_words, default=("pybullet", "mujoco"),
                       help="peer engines to run (default pybullet,mujoco; empty string for none)")
    b_sim.add_argument("--blender-python", help="a Python with bpy (its own virtual environment)")
    b_sim.add_argument("--device", default="cpu", help="our simulator's device (default: cpu)")
    b_sim.set_defaults(func=cmd_bench_sim)
    b_gen = bench_sub.add_parser("generate", help="dataset samples/s per tier, render ms, projected hours")
    b_gen.add_argument("--json", help="write the full report here")
    b_gen.add_argument("--batch", type=_positive, default=32,
                       help="cloths simulated together (a profile of params.yaml with a larger batch is also "
                            "measured at its own)")
    b_gen.add_argument("--samples", type=_positive, default=None, help="samples per tier (default: one batch)")
    b_gen.add_argument("--image-size", type=_positive, default=224, help="side of the rendered images, px (default: 224)")
    b_gen.add_argument("--device", default="cpu", help="simulator device (default: cpu)")
    b_gen.add_argument("--breakdown", action="store_true",
                       help="also split each tier's kernel time into the parts of a frame (processor cycles: list checks, "
                            "rebuilds, constraints, contacts, ...)")
    b_gen.add_argument("--no-one-lane", action="store_true",
                       help="skip the same tiers run one cloth per lane (the lanes' speed-up)")
    b_gen.add_argument("--no-profile-batches", action="store_true",
                       help="project every profile from --batch, without measuring larger profile batches at their own")
    b_gen.add_argument("--cloth-model", default=None, metavar="NAME",
                       help="named cloth model measured (default: generate's, blender_crease)")
    b_gen.add_argument("--tier-ranges", default=None, metavar="NAME",
                       help="named tier ranges measured (default: generate's, blender_fit)")
    b_gen.add_argument("--baseline", default="symmetric:paper", metavar="MODEL:RANGES",
                       help="cloth model and tier ranges also measured in the same run, on the same seeds, for the "
                            "cost ratio (default: symmetric:paper, the model before the calibration; 'none' to skip)")
    b_gen.set_defaults(func=cmd_bench_generate)
    b_mod = bench_sub.add_parser("model", help="reconstruction ms per image and training samples/s")
    b_mod.add_argument("--json", help="write the full report here")
    b_mod.add_argument("--configs", type=_words, default=("cpu", "paper"),
                       help="model presets of model/configs.py, comma-separated (default: cpu,paper)")
    b_mod.add_argument("--batch", type=_ints, default=(1, 32), help="batch sizes, comma-separated (default: 1,32)")
    b_mod.add_argument("--reps", type=_positive, default=5, help="timed repetitions of each (default: 5)")
    b_mod.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    b_mod.set_defaults(func=cmd_bench_model)
    b_loss = bench_sub.add_parser("losses", help="the soft silhouette and the chamfer metric against their dense forms")
    b_loss.add_argument("--json", help="write the full report here")
    b_loss.add_argument("--points", type=_positive, default=150_000, help="points per chamfer cloud (default: 150000)")
    b_loss.add_argument("--reps", type=_positive, default=3,
                        help="timed calls after the first, their median taken (default: 3)")
    b_loss.set_defaults(func=cmd_bench_losses)
    for path, p in verb_parsers(parser):
        if not p.epilog and " ".join(path) in EXAMPLES:
            p.epilog = "example: " + EXAMPLES[" ".join(path)]
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one verb; returns its exit code.

    Bad input (any `trtm_bench.errors.InputError`, or a given path that is missing or of the wrong kind)
    is printed as one `error: <message>` line on stderr with exit code 2, like argparse's own errors;
    other exceptions are faults of the toolkit and keep their traceback. `-v` shows the traceback always.
    """
    from trtm_bench.errors import run_command

    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    return run_command(args.func, args, verbose=args.verbose)


if __name__ == "__main__":
    sys.exit(main())
