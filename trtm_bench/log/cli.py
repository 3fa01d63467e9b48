"""`trtm-bench view EPISODE [--web]` and `trtm-bench episodes DIR`.

`view` starts the Rerun viewer on an episode's `.rrd` (native, or `--web`: the web viewer bundled
with rerun-sdk, served on localhost). The `rerun` launcher is a Python script that starts the
viewer binary as its child and leaves that child running if only the launcher is killed, so the
viewer runs in a process group of its own and `stop_viewer` ends the whole group.

`episodes` lists the episodes under a folder (every `*.mcap`, recursively) with their final metrics,
read from each file's `/metrics` JSON channel. A file that cannot be read (damaged bytes, a CRC
mismatch, not an MCAP file) gets a row of its own, status "unreadable", and a line on stderr naming
the file and what is wrong; the rest are listed as usual. The exit status is 1 when any file is
unreadable (or there is none), so a script sees the damage; truncated episodes (no footer: a writer
killed or still writing) are listed as "truncated" and do not count, since a run in progress always
has some.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from trtm_bench.log.events import SUFFIXES

# The status of a listed file that is not a readable episode.
UNREADABLE = "unreadable"


def episode_file(episode: str | Path, suffix: str) -> Path:
    """The `suffix` file of an episode given as a stem or as any of its files."""
    path = Path(episode)
    if path.suffix in SUFFIXES.values():
        path = path.with_suffix("")
    out = path.with_name(path.name + suffix)
    if not out.is_file():
        raise FileNotFoundError(f"{episode}: no episode file {out}")
    return out


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def viewer_command(rrd: str | Path, *, web: bool = False, web_port: int | None = None,
                   grpc_port: int | None = None) -> list[str]:
    """The `rerun` command line that shows `rrd`: the native viewer, or the web viewer on localhost."""
    from trtm_bench.log.read import rerun_cli

    cmd = [rerun_cli()]
    if web:
        cmd += ["--web-viewer", "--bind", "127.0.0.1",
                "--web-viewer-port", str(web_port if web_port is not None else free_port()),
                "--port", str(grpc_port if grpc_port is not None else free_port())]
    else:
        cmd += ["--new"]
    return cmd + [str(rrd)]


def start_viewer(cmd: list[str], **popen: Any) -> subprocess.Popen:
    """Start the viewer in a new session (its own process group), so it can be stopped whole."""
    return subprocess.Popen(cmd, start_new_session=True, **popen)


def group_members(pgid: int) -> list[int]:
    """Pids of the live (non-zombie) processes in process group `pgid`."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue  # the process ended while we looked
        if int(fields[2]) == pgid and fields[0] != "Z":
            pids.append(int(stat.parent.name))
    return pids


def group_alive(pgid: int) -> bool:
    """Whether any live process of group `pgid` remains."""
    return bool(group_members(pgid))


def stop_viewer(proc: subprocess.Popen, timeout_s: float = 5.0) -> int | None:
    """Stop the viewer and everything it started; return the launcher's exit code.

    The launcher's children are signalled first, so the launcher reaps them and exits on its own;
    whatever is left of the group then gets SIGTERM and, after `timeout_s`, SIGKILL.
    """
    pgid = proc.pid  # start_new_session: the group id is the launcher's pid
    for pid in group_members(pgid):
        if pid != proc.pid:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pass
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if not group_alive(pgid):
            break
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            break
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and group_alive(pgid):
            proc.poll()
            time.sleep(0.05)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None


def cmd_view(args: argparse.Namespace) -> int:
    rrd = episode_file(args.episode, SUFFIXES["rerun"])
    web_port = args.port if args.web else None
    cmd = viewer_command(rrd, web=args.web, web_port=web_port)
    if args.web:
        port = cmd[cmd.index("--web-viewer-port") + 1]
        print(f"serving {rrd} at http://127.0.0.1:{port} (Ctrl-C stops it)")
    proc = start_viewer(cmd)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        return 130
    finally:
        stop_viewer(proc)


# ---------------------------------------------------------------------------------------------
# episodes
# ---------------------------------------------------------------------------------------------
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


def cmd_episodes(args: argparse.Namespace) -> int:
    from trtm_bench.io import atomic_write_text

    table = list_episodes(args.dir)
    if table.empty:
        print(f"{args.dir}: no episodes (*.mcap)")
        return 1
    if args.csv:
        atomic_write_text(args.csv, table.to_csv(index=False))
    problems = table.pop("problem").dropna().tolist() if "problem" in table else []
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="-"))
    for problem in problems:
        print(f"unreadable episode: {problem}", file=sys.stderr)
    if problems:
        print(f"{args.dir}: {len(problems)} of {len(table)} episodes unreadable", file=sys.stderr)
    return 1 if problems else 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `view` and `episodes` to the `trtm-bench` subcommands."""
    view = sub.add_parser("view", help="open an episode (.rrd) in the Rerun viewer")
    view.add_argument("episode", help="episode stem or file (e.g. data/trials/dual_arm/flat/000003[.rrd])")
    view.add_argument("--web", action="store_true", help="serve the bundled web viewer on localhost instead")
    view.add_argument("--port", type=int, default=9090, help="web viewer HTTP port (with --web)")
    view.set_defaults(func=cmd_view)

    eps = sub.add_parser(
        "episodes", help="table of the episodes under a folder with their final metrics",
        description="List every *.mcap episode under DIR with its status (complete, truncated or unreadable), steps "
                    "and final metrics. An unreadable file (damaged bytes, a CRC mismatch) is listed as such and named "
                    "on stderr with what is wrong; the rest are listed as usual. Exit status: 0 when every file is "
                    "readable (truncated episodes, e.g. of a run still writing, included), 1 when any is unreadable "
                    "or there is none.")
    eps.add_argument("dir", help="folder searched recursively for *.mcap episodes")
    eps.add_argument("--csv", help="also write the table as CSV here (with a problem column when a file is unreadable)")
    eps.set_defaults(func=cmd_episodes)
