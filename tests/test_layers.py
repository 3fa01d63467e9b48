"""The house rules of `shared/DESIGN.md`: a package imports only packages above it, never one below,
and no module reaches itself through its imports."""

from __future__ import annotations

from pathlib import Path

from trtm_bench.sources import _dotted, _module_file, imported_modules

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "trtm_bench"
# Top to bottom; the top-level helpers (io, errors, sources, config) may be imported by anyone.
LAYERS = ["cloth", "render", "robot", "log", "data", "model", "eval", "manip", "gap", "report", "bench"]
HELPERS = {"io", "errors", "sources", "config", "__init__"}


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
