"""The Rerun viewer on an episode's `.rrd`: native, or the web viewer bundled with rerun-sdk, served on
localhost.

The `rerun` launcher is a Python script that starts the viewer binary as its child and leaves that
child running if only the launcher is killed, so the viewer runs in a process group of its own
(`start_viewer`) and `stop_viewer` ends the whole group.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

from trtm_bench.log.events import SUFFIXES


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


def run_viewer(cmd: list[str]) -> int:
    """Run the viewer command `cmd` until it exits; returns its exit code, or 130 on Ctrl-C.

    The viewer starts in a process group of its own (`start_viewer`) and is stopped whole
    (`stop_viewer`) however the wait ends, so no viewer outlives the command that started it.
    """
    proc = start_viewer(cmd)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        return 130
    finally:
        stop_viewer(proc)
