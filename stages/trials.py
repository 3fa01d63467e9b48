"""DVC stage `trials`: the baselines trained in the simulator, then every Fig. 5 trial at the profile's counts.

Trials and baselines resume only into results made by the same code, querying list, reconstruction
model and params (bar the counts): `provenance.json` under data/trials records their fingerprint, and
a run that finds another (or none beside earlier results) starts over, so a changed simulator or
policy never mixes with trials simulated before it.

Layout under data/trials: dual_arm/<target>/<gt|re|gt-rollout|re-rollout|value-net|random>/ (the rollout
extension of ours on `manip.rollout.targets`) and single_arm/<ours|vcd>/, each
with trials.csv, summary.json and episodes/. Trials resume (finished ones are skipped); a baseline
model already trained is reused. Simu-RE runs only when the reconstruction checkpoint exists.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import logging
import shutil
from pathlib import Path

from trtm_bench.io import atomic_write_json, hash_files
from trtm_bench.manip.cli import main as trial_main
from trtm_bench.manip.cli import stage_params
from trtm_bench.sources import reached_files

log = logging.getLogger("stages.trials")
ROOT = Path(__file__).resolve().parents[1]  # the project: stages/ and trtm_bench/


@functools.cache
def code_files() -> tuple[str, ...]:
    """What the trials' results depend on besides the params: this script and every toolkit module
    it reaches through its imports (the stage's code deps in dvc.yaml cover the same)."""
    return tuple(str(f) for f in reached_files([Path(__file__).resolve()], ROOT))


def fingerprint(params: dict, inputs: list[Path]) -> str:
    """sha256 over the code (`code_files`), the input files that exist and the params without the counts."""
    h = hash_files(hashlib.sha256(), [ROOT / e for e in code_files()], ROOT)
    for f in inputs:
        if f.is_file():
            h.update(hashlib.sha256(f.read_bytes()).digest())
    kept = {k: v for k, v in params.items() if k not in ("count", "counts")}
    h.update(json.dumps(kept, sort_keys=True, default=str).encode())
    return h.hexdigest()


def start_or_resume(out: Path, models: Path, print_: str) -> None:
    """Keep `out` and `models` when `out/provenance.json` holds `print_`; else empty them first."""
    record = out / "provenance.json"
    try:
        theirs = json.loads(record.read_text()).get("fingerprint") if record.exists() else None
    except (json.JSONDecodeError, AttributeError):
        theirs = None
    stale = [d for d in (out, models) if d.exists() and any(d.iterdir())]
    if theirs != print_ and stale:
        log.warning("%s: made by other code, inputs or params (fingerprint %s, now %s): starting over", out,
                    theirs, print_)
        for d in stale:
            for child in d.iterdir():
                shutil.rmtree(child) if child.is_dir() else child.unlink()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(record, {"fingerprint": print_, "code": list(code_files())})


def run(argv: list[str]) -> None:
    log.info("trtm-bench %s", " ".join(argv))
    code = trial_main(argv)
    if code:
        raise SystemExit(code)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--querying", default="data/manip/querying.json")
    parser.add_argument("--out", default="data/trials")
    parser.add_argument("--baselines", default="data/manip/baselines")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    p = stage_params(args.params)
    b, out, models = p["baseline"], Path(args.out), Path(args.baselines)
    seed, count = str(p["seed"]), str(p["count"])
    common = ["--count", count, "--seed", seed, "--template", p["template"], "--noise", str(p["noise"]),
              "--test-rotations", str(p["test_rotations"]), "--cloth-model", str(p.get("cloth_model") or "symmetric"),
              "--tier-ranges", str(p.get("tier_ranges") or "paper")]
    tiers = (p.get("tiers") or {}).get(p["profile"])
    if tiers:
        common += ["--tiers", ",".join(tiers)]
    fling = ["--fling", json.dumps(p.get("fling") or {})]
    checkpoint = Path(p["checkpoint"]) if p.get("checkpoint") else None
    start_or_resume(out, models, fingerprint(p, [Path(args.querying)] + ([checkpoint] if checkpoint else [])))
    vn, dyn = models / "value_net.pt", models / "vcd.pt"
    if not vn.exists():
        run(["trial", "train", "--baseline", "value-net", "--samples", str(b["value_net_samples"]),
             "--epochs", str(b["value_net_epochs"]), "--seed", seed, "--out", str(vn)])
    if not dyn.exists():
        run(["trial", "train", "--baseline", "vcd", "--samples", str(b["vcd_samples"]),
             "--epochs", str(b["vcd_epochs"]), "--seed", seed, "--out", str(dyn)])
    rollout = p.get("rollout") or {"candidates": 8, "targets": []}
    for target in ("flat", "triangle", "rectangle"):
        base = ["trial", "dual-arm", "--target", target, *common, *fling]
        run(base + ["--querying", args.querying, "--out", str(out / "dual_arm" / target / "gt")])
        if checkpoint and checkpoint.exists():
            run(base + ["--mesh", "re", "--checkpoint", str(checkpoint), "--querying", args.querying,
                        "--out", str(out / "dual_arm" / target / "re")])
        else:
            log.warning("no reconstruction checkpoint %s: Simu-RE skipped", checkpoint)
        if target in rollout["targets"]:
            ro = ["--policy", "rollout", "--candidates", str(rollout["candidates"]), "--querying", args.querying]
            for v in rollout.get("variants") or []:  # flings tried through each pair beside the trials' own
                ro += ["--variant", ",".join(f"{k}={v[k]}" for k in v)]
            ro += ["--partial-levels", str(rollout.get("partial_levels", 0))]
            ro += ["--tip-levels", str(rollout.get("tip_levels", 0))]
            run(base + ro + ["--out", str(out / "dual_arm" / target / "gt-rollout")])
            if checkpoint and checkpoint.exists():
                run(base + ro + ["--mesh", "re", "--checkpoint", str(checkpoint),
                                 "--out", str(out / "dual_arm" / target / "re-rollout")])
        run(base + ["--policy", "value-net", "--value-net", str(vn), "--out", str(out / "dual_arm" / target / "value-net")])
        run(base + ["--policy", "random", "--out", str(out / "dual_arm" / target / "random")])
    run(["trial", "single-arm", "--policy", "ours", *common, "--out", str(out / "single_arm" / "ours")])
    run(["trial", "single-arm", "--policy", "vcd", "--vcd", str(dyn), "--shots", str(b["vcd_shots"]), *common,
         "--out", str(out / "single_arm" / "vcd")])


if __name__ == "__main__":
    main()
