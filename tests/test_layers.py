"""The house rules of `shared/DESIGN.md`: a package imports only packages above it, never one below,
and no module reaches itself through its imports; the public functions and classes of the packages in
`DOCUMENTED` carry docstrings."""

from __future__ import annotations

import ast
from pathlib import Path

from trtm_bench.sources import _dotted, _module_file, imported_modules

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "trtm_bench"
# Top to bottom; the top-level helpers (io, errors, sources, config) may be imported by anyone.
LAYERS = ["cloth", "render", "robot", "log", "data", "model", "eval", "manip", "gap", "report", "bench"]
HELPERS = {"io", "errors", "sources", "config", "__init__"}
# Packages whose every public function, method and class (name without a leading `_`, nested ones too) has a docstring.
DOCUMENTED = ("gap", "manip")


def _package(f: Path) -> str:
    rel = f.relative_to(PACKAGE).parts
    return rel[0] if len(rel) > 1 else Path(rel[0]).stem


def test_no_package_imports_one_below_it():
    upward = []
    for f in sorted(PACKAGE.rglob("*.py")):
        pkg = _package(f)
        if pkg == "cli":  # the command line sits below everything
            continue
        for m in imported_modules(f, ROOT):
            parts = m.split(".")
            if len(parts) < 2 or parts[1] in HELPERS or parts[1] == pkg:
                continue
            if pkg in HELPERS or parts[1] == "cli" or LAYERS.index(parts[1]) > LAYERS.index(pkg):
                upward.append(f"{f.relative_to(ROOT)} -> {m}")
    assert upward == []


def test_no_import_circles():
    graph = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        me = _dotted(ROOT, f)
        graph[me] = {m for m in imported_modules(f, ROOT, with_packages=False)
                     if m != me and _module_file(ROOT, m) is not None}
    # Tarjan's strongly connected components, iteratively
    index, low, on, stack, circles, counter = {}, {}, set(), [], [], [0]

    def visit(start):
        work = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = counter[0]; counter[0] += 1; stack.append(start); on.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in graph:
                    continue
                if w not in index:
                    index[w] = low[w] = counter[0]; counter[0] += 1; stack.append(w); on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop(); on.discard(w); comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        circles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert circles == []


def test_stages_call_the_library_not_a_command_line():
    # a stage calls library functions with typed arguments; a verb's module only parses and prints
    through_cli = {}
    for f in sorted((ROOT / "stages").glob("*.py")):
        clis = sorted(m for m in imported_modules(f, ROOT) if m.split(".")[-1] == "cli" or m.endswith("_cli"))
        if clis:
            through_cli[f.name] = clis
    assert through_cli == {}


def _undocumented(folder: Path) -> tuple[int, list[str]]:
    """How many public functions, methods and classes the modules under `folder` define (a name without a
    leading `_`, at any depth: nested functions, methods of private classes), and those without a docstring
    as "path:line dotted.name" in file and line order."""
    checked, missing = 0, []
    for f in sorted(folder.rglob("*.py")):
        tree = ast.parse(f.read_text(), filename=str(f))
        todo = [(tree, "")]
        while todo:
            node, prefix = todo.pop()
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    name = prefix + child.name
                    if not child.name.startswith("_"):
                        checked += 1
                        if ast.get_docstring(child) is None:
                            missing.append((str(f.relative_to(folder.parent)), child.lineno, name))
                    todo.append((child, name + "."))
                else:  # defs inside if / with / try blocks keep the enclosing name
                    todo.append((child, prefix))
    return checked, [f"{path}:{line} {name}" for path, line, name in sorted(missing)]


def test_undocumented_finds_every_public_name_without_a_docstring(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "mod.py").write_text(
        'def shown():\n    """Doc."""\n\n'
        "def bare():\n    def inner():\n        pass\n\n"
        "class _Hidden:\n    def method(self):\n        pass\n\n    def _private(self):\n        pass\n\n"
        'class Shown:\n    """Doc."""\n\n    if True:\n        def branch(self):\n            pass\n')
    checked, missing = _undocumented(tmp_path / "pkg")
    assert checked == 6
    assert missing == ["pkg/mod.py:4 bare", "pkg/mod.py:5 bare.inner", "pkg/mod.py:9 _Hidden.method",
                       "pkg/mod.py:19 Shown.branch"]


def test_public_functions_and_classes_have_docstrings():
    missing = []
    for package in DOCUMENTED:
        checked, undocumented = _undocumented(PACKAGE / package)
        assert checked > 50, f"{package}: only {checked} public definitions found"
        missing += undocumented
    assert missing == [], f"{len(missing)} without a docstring:\n" + "\n".join(missing)
