"""The toolkit's own error for bad input.

Every error that a reader raises about a file or an argument a person gave (a malformed label file,
a corrupt shard, a checkpoint of another model) derives from `InputError`; its message names the
file, the field and what was expected. The command line prints such an error as one `error: ...`
line and exits with code 2; any other exception is a fault of the toolkit and keeps its traceback.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable
from typing import Any


class InputError(ValueError):
    """Bad input: a file or argument that is missing, malformed or not what the reader expects."""


# Exit code of a command refused for bad input (argparse uses the same for bad arguments).
BAD_INPUT_EXIT = 2

# OS errors about a path: bad input when the path is one the person gave (or lies under one).
_PATH_ERRORS = (FileNotFoundError, IsADirectoryError, NotADirectoryError, FileExistsError)


def _given_paths(args: Any) -> list[str]:
    """Every string (and string in a list or tuple) among the parsed arguments: the paths a person may have given."""
    values = vars(args).values() if hasattr(args, "__dict__") else ()
    out = []
    for value in values:
        items = value if isinstance(value, (list, tuple)) else (value,)
        out += [v for v in items if isinstance(v, os.PathLike) or (isinstance(v, str) and v)]
    return [os.path.abspath(v) for v in out]


def _about_given_path(exc: OSError, given: list[str]) -> bool:
    names = [n for n in (exc.filename, exc.filename2) if isinstance(n, (str, bytes, os.PathLike))]
    if not names:
        return True  # raised by the toolkit itself with a message naming the path
    for name in names:
        path = os.path.abspath(os.fsdecode(name))
        for g in given:
            if path == g or path.startswith(g.rstrip(os.sep) + os.sep) or g.startswith(path.rstrip(os.sep) + os.sep):
                return True
    return False


def is_bad_input(exc: BaseException, args: Any = None) -> bool:
    """True for an error about the person's input: any `InputError`, or a missing / wrong-kind path they gave."""
    if isinstance(exc, InputError):
        return True
    return isinstance(exc, _PATH_ERRORS) and _about_given_path(exc, _given_paths(args) if args is not None else [])


def run_command(func: Callable[[Any], int | None], args: Any, verbose: bool = False) -> int:
    """Run one verb `func(args)` and return its exit code.

    Bad input (`is_bad_input`) is printed as `error: <message>` on stderr and gives exit code 2,
    after its traceback where `verbose`; any other exception is a fault of the toolkit and propagates
    with its traceback.
    """
    try:
        return int(func(args) or 0)
    except (InputError, *_PATH_ERRORS) as exc:
        if not is_bad_input(exc, args):
            raise
        if verbose:
            traceback.print_exception(exc, file=sys.stderr)
        print(f"error: {exc}", file=sys.stderr)
        return BAD_INPUT_EXIT


def run_script(main: Callable[[], object]) -> None:
    """Run a script's `main()` (a DVC stage) and exit with its code: bad input (`InputError`, e.g. a
    malformed params.yaml) ends it with one `error: ...` line on stderr and exit code 2, as on the command line."""
    raise SystemExit(run_command(lambda _args: main(), None))
