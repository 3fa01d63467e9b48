"""Every stage's `dvc.yaml` deps cover the toolkit modules the stage reaches through its imports,
so a code change reruns every stage whose results it can move."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from trtm_bench.cli import _COMMANDS
from trtm_bench.sources import covered, reached_files

ROOT = Path(__file__).resolve().parents[1]


def _stage_entries(cmd: str) -> list[str]:
    m = re.match(r"python (stages/\w+\.py)", cmd)
    if m:
        return [m.group(1)]
    m = re.match(r"trtm-bench (\S+)", cmd)
    assert m, f"a stage command this test does not know how to follow: {cmd!r}"
    module = f"trtm_bench.{m.group(1)}.cli"
    assert module in _COMMANDS, f"verb {m.group(1)!r}: expected its module {module} among the CLI's commands"
    return ["trtm_bench/cli.py", module.replace(".", "/") + ".py"]


def _stages() -> dict[str, dict]:
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    return {name: st.get("do", st) for name, st in stages.items()}


def test_every_stage_depends_on_the_code_it_imports():
    missing = {}
    for name, body in _stages().items():
        deps = [str(d) for d in body.get("deps", [])]
        if body["cmd"].startswith("trtm-bench "):
            # The CLI's own module runs, but only its module-level imports (stdlib): its verbs import lazily.
            files = [Path(f) for f in _stage_entries(body["cmd"])[:1]]
            files += reached_files(_stage_entries(body["cmd"])[1:], ROOT)
        else:
            files = reached_files(_stage_entries(body["cmd"]), ROOT)
        lost = [str(f) for f in files if not covered(f, deps)]
        if lost:
            missing[name] = lost
    assert not missing, f"dvc.yaml: modules reached by a stage but not in its deps: {missing}"


def test_trials_fingerprint_covers_the_code_it_imports():
    import importlib.util

    spec = importlib.util.spec_from_file_location("stage_trials", ROOT / "stages" / "trials.py")
    trials = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(trials)
    code = trials.code_files()
    reached = reached_files(["stages/trials.py"], ROOT)
    assert [str(f) for f in reached if not covered(f, code)] == []
    assert "trtm_bench/model/infer.py" in [str(f) for f in reached]


def test_reached_files_follows_lazy_relative_and_parent_imports(tmp_path):
    pkg = tmp_path / "trtm_bench"
    (pkg / "a").mkdir(parents=True)
    (pkg / "b").mkdir()
    for f in ("__init__.py", "a/__init__.py", "b/__init__.py", "b/unused.py"):
        (pkg / f).write_text("")
    (pkg / "a" / "top.py").write_text("from . import near\n\ndef f():\n    from trtm_bench.b import lazy\n")
    (pkg / "a" / "near.py").write_text("from ..b.deep import x\n")
    (pkg / "b" / "lazy.py").write_text("import os\n")
    (pkg / "b" / "deep.py").write_text("x = 1\n")
    (tmp_path / "stage.py").write_text("import trtm_bench.a.top\n")
    got = [str(f) for f in reached_files(["stage.py"], tmp_path)]
    assert got == ["stage.py", "trtm_bench/__init__.py", "trtm_bench/a/__init__.py", "trtm_bench/a/near.py",
                   "trtm_bench/a/top.py", "trtm_bench/b/__init__.py", "trtm_bench/b/deep.py", "trtm_bench/b/lazy.py"]
    assert covered("trtm_bench/b/deep.py", ["trtm_bench/b"]) and not covered("trtm_bench/bb.py", ["trtm_bench/b"])
