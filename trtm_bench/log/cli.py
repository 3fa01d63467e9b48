"""`trtm-bench view EPISODE [--web]` and `trtm-bench episodes DIR`.

`view` starts the Rerun viewer on an episode's `.rrd` (native, or `--web`: the web viewer bundled
with rerun-sdk, served on localhost), in a process group of its own that is stopped whole when the
command ends (`log.viewer`).

`episodes` lists the episodes under a folder (every `*.mcap`, recursively) with their final metrics,
read from each file's `/metrics` JSON channel (`log.episodes.list_episodes`). A file that cannot be read (damaged bytes, a CRC
mismatch, not an MCAP file) gets a row of its own, status "unreadable", and a line on stderr naming
the file and what is wrong; the rest are listed as usual. The exit status is 1 when any file is
unreadable (or there is none), so a script sees the damage; truncated episodes (no footer: a writer
killed or still writing) are listed as "truncated" and do not count, since a run in progress always
has some.
"""

from __future__ import annotations

import argparse
import sys

from trtm_bench.log.events import SUFFIXES


def cmd_view(args: argparse.Namespace) -> int:
    from trtm_bench.log.viewer import episode_file, run_viewer, viewer_command

    rrd = episode_file(args.episode, SUFFIXES["rerun"])
    web_port = args.port if args.web else None
    cmd = viewer_command(rrd, web=args.web, web_port=web_port)
    if args.web:
        port = cmd[cmd.index("--web-viewer-port") + 1]
        print(f"serving {rrd} at http://127.0.0.1:{port} (Ctrl-C stops it)")
    return run_viewer(cmd)


def cmd_episodes(args: argparse.Namespace) -> int:
    from trtm_bench.io import atomic_write_text
    from trtm_bench.log.episodes import list_episodes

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
