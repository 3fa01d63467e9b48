"""The episodes under a folder (every `*.mcap`, recursively) with their final metrics, read from each
file's `/metrics` JSON channel.

A file that cannot be read (damaged bytes, a CRC mismatch, not an MCAP file) gets a row of its own,
status "unreadable", with a `problem` naming the file and what is wrong; the rest are listed as usual.
Truncated episodes (no footer: a writer killed or still writing) are listed as "truncated".
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from trtm_bench.log.events import SUFFIXES

# The status of a listed file that is not a readable episode.
UNREADABLE = "unreadable"


def episode_row(mcap_path: Path, root: Path) -> dict[str, Any]:
    """One table row: episode name, completeness, steps, and the last finite value of each metric."""
    from trtm_bench.log.mcap_writer import TOPIC_METRICS
    from trtm_bench.log.read import EpisodeFileError, mcap_messages, read_mcap

    info = read_mcap(mcap_path, allow_truncated=True)
    row: dict[str, Any] = {"episode": str(mcap_path.relative_to(root).with_suffix("")),
                           "status": "complete" if info.complete else "truncated",
                           "steps": 0}
    if TOPIC_METRICS not in info.channels:
        return row
    last: dict[str, float] = {}
    max_step = -1
    for _, msg in mcap_messages(mcap_path, TOPIC_METRICS, allow_truncated=True):
        if not (isinstance(msg, dict) and isinstance(msg.get("step"), int) and isinstance(msg.get("values"), dict)):
            raise EpisodeFileError(f"{mcap_path}: {TOPIC_METRICS} message: expected {{step: int, sim_time, "
                                   f"values: {{name: number}}}}, got {str(msg)[:80]}")
        max_step = max(max_step, msg["step"])
        for name, value in msg["values"].items():
            if isinstance(value, (int, float)) and math.isfinite(value):
                last[name] = float(value)
    row["steps"] = max_step + 1
    row.update(last)
    return row


def list_episodes(root: str | Path):
    """A pandas DataFrame, one row per `*.mcap` under `root` (sorted by name).

    A file that is not a readable episode (`EpisodeFileError`, or an OS error reading it) gets a row
    with status "unreadable", steps 0 and a `problem` column saying what is wrong (the file named),
    instead of stopping the list.
    """
    import pandas as pd
    from tqdm import tqdm

    from trtm_bench.log.read import EpisodeFileError

    root = Path(root)
    if not root.is_dir():
        raise NotADirectoryError(f"{root}: not a folder of episodes")
    files = sorted(root.rglob("*" + SUFFIXES["mcap"]))
    rows = []
    for path in tqdm(files, desc="episodes", unit="file", disable=None):
        try:
            rows.append(episode_row(path, root))
        except (EpisodeFileError, OSError) as exc:
            problem = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
            rows.append({"episode": str(path.relative_to(root).with_suffix("")), "status": UNREADABLE,
                         "steps": 0, "problem": problem})
    return pd.DataFrame(rows, columns=None if rows else ["episode", "status", "steps"])
