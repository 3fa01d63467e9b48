"""The toolkit's source files that a script or module reaches through its imports.

A stage's results depend on every module it runs, so its `dvc.yaml` deps (and any code fingerprint
a stage keeps to decide whether to resume) must cover the files found here. Imports are read from
the source (`ast`), wherever they stand (also inside functions, where the toolkit imports lazily),
and followed transitively; a module's parent packages (`__init__.py`) count as reached too. Imports
of other packages are not followed, nor names built at run time (`importlib.import_module(name)`).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

PACKAGE = "trtm_bench"


def _module_file(root: Path, dotted: str) -> Path | None:
    """`root/a/b.py` or `root/a/b/__init__.py` for the dotted name `a.b`, or None."""
    base = root.joinpath(*dotted.split("."))
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def _dotted(root: Path, file: Path) -> str:
    parts = list(file.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(file: Path, root: Path, with_packages: bool = True) -> set[str]:
    """Dotted names of the `trtm_bench` modules `file` imports (a `from m import x` gives `m`, and
    `m.x` where `x` is a module; with `with_packages` False, a `from m import x` of modules only gives
    the modules `m.x`, not the package `m` whose `__init__` Python runs first)."""
    tree = ast.parse(file.read_bytes(), filename=str(file))
    here = _dotted(root, file) if file.is_relative_to(root) else ""
    is_pkg = file.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == PACKAGE)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here.split(".") if here else []
                base = base if is_pkg else base[:-1]
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module.split(".")[0] != PACKAGE:
                continue
            subs = {f"{module}.{a.name}" for a in node.names if _module_file(root, f"{module}.{a.name}")}
            if with_packages or len(subs) < len(node.names):
                found.add(module)
            found.update(subs)
    return found


def reached_files(entries: Iterable[str | Path], root: str | Path) -> list[Path]:
    """The `trtm_bench` source files reached from `entries` (script or module files), with the
    entries themselves; paths relative to `root` (the folder that holds `trtm_bench/`), sorted."""
    root = Path(root).resolve()
    todo = [Path(e) if Path(e).is_absolute() else root / e for e in entries]
    seen: set[Path] = set()
    while todo:
        f = todo.pop().resolve()
        if f in seen:
            continue
        seen.add(f)
        for dotted in imported_modules(f, root):
            parts = dotted.split(".")
            for k in range(1, len(parts) + 1):  # the parent packages run first
                target = _module_file(root, ".".join(parts[:k]))
                if target is not None and target not in seen:
                    todo.append(target)
    return sorted(f.relative_to(root) for f in seen)


def covered(file: str | Path, deps: Iterable[str | Path]) -> bool:
    """Whether `file` (relative) is one of `deps` or inside one of them (folders)."""
    parts = Path(file).parts
    return any(parts[:len(Path(d).parts)] == Path(d).parts for d in deps)
