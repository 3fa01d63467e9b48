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
import dataclasses
import functools
import hashlib
import json
import logging
import shutil
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from trtm_bench.errors import run_command
from trtm_bench.io import atomic_write_json, hash_files
from trtm_bench.manip.params import stage_params
from trtm_bench.manip.pipeline import (
    TrialOptions,
    baseline_lines,
    run_dual_arm,
    run_single_arm,
    train_baseline,
    trials_lines,
)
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


def run(what: str, func: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """`func(*args, **kwargs)`, logged as `what`; returns what it returns. Bad input
    (`trtm_bench.errors.is_bad_input`, a missing path among the arguments included) ends the stage as it
    ends a `trtm-bench trial` verb: an `error:` line on stderr and exit code 2."""
    log.info("%s", what)
    given = [*args, *kwargs.values()]
    given += [v for a in given if dataclasses.is_dataclass(a) for v in vars(a).values()]
    result = []
    code = run_command(lambda _: result.append(func(*args, **kwargs)), SimpleNamespace(given=given))
    if code:
        raise SystemExit(code)
    return result[0]


def report(lines: list[str]) -> None:
    for line in lines:
        print(line)


def dual_arm(out: Path, target: str, options: TrialOptions, **kwargs: Any) -> None:
    """The dual-arm trials towards `target` into `out` (`run_dual_arm` with `kwargs`), reported."""
    summary = run(f"trial dual-arm --target {target} --policy {kwargs.get('policy', 'ours')} --mesh {options.mesh} "
                  f"-> {out}", run_dual_arm, str(out), target, options, **kwargs)
    report(trials_lines(str(out), summary))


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
    seed = int(p["seed"])
    tiers = (p.get("tiers") or {}).get(p["profile"])
    options = TrialOptions(count=int(p["count"]), seed=seed, template=p["template"], noise=str(p["noise"]),
                           test_rotations=int(p["test_rotations"]),
                           cloth_model=str(p.get("cloth_model") or "symmetric"),
                           tier_ranges=str(p.get("tier_ranges") or "paper"),
                           **({"tiers": tuple(str(t) for t in tiers)} if tiers else {}))
    fling = dict(p.get("fling") or {})
    checkpoint = Path(p["checkpoint"]) if p.get("checkpoint") else None
    start_or_resume(out, models, fingerprint(p, [Path(args.querying)] + ([checkpoint] if checkpoint else [])))
    vn, dyn = models / "value_net.pt", models / "vcd.pt"
    for baseline, path, key in (("value-net", vn, "value_net"), ("vcd", dyn, "vcd")):
        if not path.exists():
            history = run(f"trial train --baseline {baseline} -> {path}", train_baseline, baseline, str(path),
                          samples=int(b[f"{key}_samples"]), epochs=int(b[f"{key}_epochs"]), seed=seed)
            report(baseline_lines(str(path), baseline, history))
    with_re = checkpoint is not None and checkpoint.exists()
    re_options = dataclasses.replace(options, mesh="re", checkpoint=str(checkpoint)) if with_re else None
    rollout = p.get("rollout") or {"candidates": 8, "targets": []}
    for target in ("flat", "triangle", "rectangle"):
        folder = out / "dual_arm" / target
        dual_arm(folder / "gt", target, options, fling=fling, querying=args.querying)
        if re_options:
            dual_arm(folder / "re", target, re_options, fling=fling, querying=args.querying)
        else:
            log.warning("no reconstruction checkpoint %s: Simu-RE skipped", checkpoint)
        if target in rollout["targets"]:
            ro = {"policy": "rollout", "candidates": int(rollout["candidates"]), "querying": args.querying,
                  # flings tried through each pair beside the trials' own
                  "variants": [{str(k).strip(): float(v[k]) for k in v} for v in rollout.get("variants") or []],
                  "partial_levels": int(rollout.get("partial_levels", 0)),
                  "tip_levels": int(rollout.get("tip_levels", 0))}
            dual_arm(folder / "gt-rollout", target, options, fling=fling, **ro)
            if re_options:
                dual_arm(folder / "re-rollout", target, re_options, fling=fling, **ro)
        dual_arm(folder / "value-net", target, options, fling=fling, policy="value-net", value_net=str(vn))
        dual_arm(folder / "random", target, options, fling=fling, policy="random")
    for policy, kwargs in (("ours", {}), ("vcd", {"vcd": str(dyn), "shots": int(b["vcd_shots"])})):
        where = out / "single_arm" / policy
        summary = run(f"trial single-arm --policy {policy} -> {where}", run_single_arm, str(where), options,
                      policy=policy, **kwargs)
        report(trials_lines(str(where), summary))


if __name__ == "__main__":
    main()
