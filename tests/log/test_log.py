"""Episode logging: one event stream -> MCAP (Foxglove schemas) and RRD (Rerun), read back from both."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("rerun")
pytest.importorskip("mcap")

from trtm_bench.log import HIDDEN_RGBA, VISIBLE_RGBA, Episode
from trtm_bench.log.cli import register
from trtm_bench.log.episodes import list_episodes
from trtm_bench.log.read import (
    EpisodeFileError,
    TruncatedEpisodeError,
    mcap_messages,
    read_mcap,
    read_rrd,
    rrd_values,
    verify_rrd,
)
from trtm_bench.log.viewer import free_port, group_alive, start_viewer, stop_viewer, viewer_command

URDF = textwrap.dedent("""\
    <?xml version="1.0"?>
    <robot name="two_link">
      <link name="base"><visual><geometry><box size="0.1 0.1 0.05"/></geometry></visual></link>
      <link name="upper">
        <visual><origin xyz="0 0 0.15"/><geometry><cylinder radius="0.02" length="0.3"/></geometry></visual>
      </link>
      <link name="fore">
        <visual><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.015" length="0.2"/></geometry></visual>
      </link>
      <joint name="shoulder" type="revolute">
        <parent link="base"/><child link="upper"/><origin xyz="0 0 0.05"/><axis xyz="0 1 0"/>
        <limit lower="-2" upper="2" effort="10" velocity="2"/>
      </joint>
      <joint name="elbow" type="revolute">
        <parent link="upper"/><child link="fore"/><origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>
        <limit lower="-2.5" upper="2.5" effort="10" velocity="2"/>
      </joint>
    </robot>
    """)
N_STEPS = 5
DT = 0.05
JOINTS = ["shoulder", "elbow"]


def _grid(n: int = 4, side_m: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """An n x n cloth grid in the z=0 plane: vertices [n*n, 3] m, faces [2(n-1)^2, 3]."""
    xs = np.linspace(0.0, side_m, n)
    vertices = np.array([[x, y, 0.0] for y in xs for x in xs])
    faces = []
    for r in range(n - 1):
        for c in range(n - 1):
            a = r * n + c
            faces += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return vertices, np.array(faces)


def _trial(seed: int) -> dict:
    """The synthetic episode's per-step data, seeded."""
    rng = np.random.default_rng(seed)
    vertices, faces = _grid()
    steps = []
    for s in range(N_STEPS):
        steps.append({
            "depth": rng.uniform(0.5, 0.7, (6, 8)).astype(np.float32),
            "color": rng.integers(0, 256, (6, 8, 3), dtype=np.uint8),
            "vertices": vertices + rng.normal(0, 0.005, vertices.shape) + [0, 0, 0.02 * s],
            "visible": rng.random(len(vertices)) < 0.6,
            "groups": rng.uniform(0, 0.3, (5, 3)),
            "groups_visible": rng.random(5) < 0.5,
            "chosen": (1, 3) if s == 2 else None,
            "grippers": rng.uniform(0, 0.3, (2, 3)),
            "closed": np.array([s >= 2, s >= 3]),
            "q": np.array([0.2 * s, -0.1 * s]),
            "metrics": {"coverage": 0.4 + 0.1 * s, "iou": float("nan") if s == 0 else 0.5 + 0.05 * s},
        })
    return {"faces": faces, "steps": steps, "metadata": {"trial": seed, "target": "flat", "arm": "dual"}}


def _log(stem: Path, trial: dict, **kw) -> None:
    with Episode(stem, metadata=trial["metadata"], urdf=URDF, **kw) as ep:
        ep.params({"seed": trial["metadata"]["trial"], "flings": 1})
        for s, d in enumerate(trial["steps"]):
            t = s * DT
            ep.observation(s, t, d["depth"], d["color"])
            ep.mesh(s, t, "simulated", d["vertices"], trial["faces"], d["visible"])
            ep.groups(s, t, d["groups"], d["groups_visible"], d["chosen"])
            ep.grippers(s, t, d["grippers"], d["closed"])
            ep.joints(s, t, JOINTS, d["q"])
            ep.metrics(s, t, d["metrics"])
        ep.mesh(N_STEPS - 1, (N_STEPS - 1) * DT, "reconstructed", trial["steps"][-1]["vertices"], trial["faces"])


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    root = tmp_path_factory.mktemp("trials")
    stem = root / "dual_arm" / "flat" / "000003"
    trial = _trial(3)
    _log(stem, trial)
    return stem, trial


def test_mcap_reads_back_channels_counts_and_values(episode):
    stem, trial = episode
    info = read_mcap(stem.with_suffix(".mcap"))
    assert info.complete
    assert info.channels == {
        "/episode": "trtm_bench.Episode", "/camera/depth": "foxglove.RawImage", "/camera/color": "foxglove.RawImage",
        "/meshes/simulated": "foxglove.SceneUpdate", "/meshes/reconstructed": "foxglove.SceneUpdate",
        "/groups": "foxglove.PointCloud", "/grippers": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransforms",
        "/joint_states": "foxglove.JointStates", "/metrics": "trtm_bench.Metrics"}
    per_step = ["/camera/depth", "/camera/color", "/meshes/simulated", "/groups", "/grippers", "/tf",
                "/joint_states", "/metrics"]
    assert {t: info.message_counts[t] for t in per_step} == {t: N_STEPS for t in per_step}
    assert info.message_counts["/episode"] == 2 and info.message_counts["/meshes/reconstructed"] == 1
    assert info.attachments == {"robot.urdf": URDF.encode()}
    assert {k: json.loads(v) for k, v in info.metadata["episode"].items()} == trial["metadata"]

    path = stem.with_suffix(".mcap")
    depth = list(mcap_messages(path, "/camera/depth"))
    assert [t for t, _ in depth] == [round(s * DT * 1e9) for s in range(N_STEPS)]
    img = depth[2][1]
    assert (img.encoding, img.width, img.height, img.step) == ("32FC1", 8, 6, 32)
    np.testing.assert_array_equal(np.frombuffer(img.data, "<f4").reshape(6, 8), trial["steps"][2]["depth"])
    color = list(mcap_messages(path, "/camera/color"))[4][1]
    np.testing.assert_array_equal(np.frombuffer(color.data, np.uint8).reshape(6, 8, 3), trial["steps"][4]["color"])

    tri = list(mcap_messages(path, "/meshes/simulated"))[1][1].entities[0].triangles[0]
    pts = np.array([[p.x, p.y, p.z] for p in tri.points])
    np.testing.assert_allclose(pts, trial["steps"][1]["vertices"], atol=1e-6)
    assert list(tri.indices) == trial["faces"].reshape(-1).tolist()
    rgba = np.round(np.array([[c.r, c.g, c.b, c.a] for c in tri.colors]) * 255).astype(int)
    want = np.where(trial["steps"][1]["visible"][:, None], VISIBLE_RGBA, HIDDEN_RGBA)
    np.testing.assert_array_equal(rgba, want)

    cloud = list(mcap_messages(path, "/groups"))[2][1]
    rec = np.frombuffer(cloud.data, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("visible", "u1"), ("chosen", "u1")])
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "visible", "chosen"]
    np.testing.assert_allclose(np.stack([rec["x"], rec["y"], rec["z"]], 1), trial["steps"][2]["groups"], atol=1e-6)
    np.testing.assert_array_equal(rec["visible"].astype(bool), trial["steps"][2]["groups_visible"])
    assert np.flatnonzero(rec["chosen"]).tolist() == [1, 3]

    joints = [m for _, m in mcap_messages(path, "/joint_states")]
    assert [j.name for j in joints[3].joints] == JOINTS
    np.testing.assert_allclose([j.position for j in joints[3].joints], trial["steps"][3]["q"])
    tf = list(mcap_messages(path, "/tf"))[3][1].transforms
    assert [(t.parent_frame_id, t.child_frame_id) for t in tf] == [("world", "gripper_0"), ("world", "gripper_1")]
    np.testing.assert_allclose([tf[1].translation.x, tf[1].translation.y, tf[1].translation.z],
                               trial["steps"][3]["grippers"][1])
    spheres = list(mcap_messages(path, "/grippers"))[2][1].entities[0].spheres
    assert len(spheres) == 2 and spheres[0].color.r != spheres[1].color.r  # closed vs open at step 2

    metrics = [m for _, m in mcap_messages(path, "/metrics")]
    assert [m["step"] for m in metrics] == list(range(N_STEPS))
    assert metrics[0]["values"] == {"coverage": 0.4, "iou": None}  # NaN -> null
    assert metrics[4]["values"]["iou"] == pytest.approx(0.7)
    params = [m for _, m in mcap_messages(path, "/episode")]
    assert params == [{"kind": "metadata", "values": trial["metadata"]},
                      {"kind": "params", "values": {"seed": 3, "flings": 1}}]


def test_rrd_verifies_and_reads_back_entities_counts_and_values(episode):
    stem, trial = episode
    path = stem.with_suffix(".rrd")
    assert "verified without error" in verify_rrd(path)
    info = read_rrd(path)
    assert info.complete and info.has_blueprint and info.application_id == "trtm_bench"
    assert info.timelines == {"step", "sim_time"}
    per_step = ["/camera/depth", "/camera/color", "/meshes/simulated", "/groups", "/grippers",
                "/robot/joint_positions/shoulder", "/robot/joint_positions/elbow", "/metrics/coverage",
                "/metrics/iou"]
    assert {e: info.rows[e] for e in per_step} == {e: N_STEPS for e in per_step}
    assert info.rows["/meshes/reconstructed"] == 1
    assert info.rows["/robot/transforms"] == N_STEPS * len(JOINTS)
    assert info.rows["/groups/chosen"] == 2  # the chosen pair at step 2, cleared at step 3
    assert {"/world", "/episode/metadata", "/episode/params", "/robot/two_link"} <= info.static
    assert any(e.startswith("/robot/two_link/visual_geometries/fore") for e in info.static)
    assert "Mesh3D:vertex_colors" in info.components["/meshes/simulated"]

    coverage = rrd_values(path, "/metrics/coverage", "Scalars:scalars")
    assert [(s, t) for s, t, _ in coverage] == [(s, pytest.approx(s * DT)) for s in range(N_STEPS)]
    np.testing.assert_allclose([v[0] for _, _, v in coverage], [0.4 + 0.1 * s for s in range(N_STEPS)])
    assert np.isnan(rrd_values(path, "/metrics/iou", "Scalars:scalars")[0][2][0])
    verts = rrd_values(path, "/meshes/simulated", "Mesh3D:vertex_positions")[3][2]
    np.testing.assert_allclose(np.array(verts), trial["steps"][3]["vertices"], atol=1e-6)
    colors = rrd_values(path, "/meshes/simulated", "Mesh3D:vertex_colors")[3][2]
    blue, red = (_rgba_u32(VISIBLE_RGBA), _rgba_u32(HIDDEN_RGBA))
    assert colors == [blue if v else red for v in trial["steps"][3]["visible"]]
    elbow = rrd_values(path, "/robot/joint_positions/elbow", "Scalars:scalars")
    np.testing.assert_allclose([v[0] for _, _, v in elbow], [st["q"][1] for st in trial["steps"]])
    [(step, _, text)] = rrd_values(path, "/episode/metadata", "TextDocument:text")
    assert step is None and json.loads(text[0]) == trial["metadata"]  # static
    [buffer] = rrd_values(path, "/camera/depth", "DepthImage:buffer")[2][2]
    [fmt] = rrd_values(path, "/camera/depth", "DepthImage:format")[2][2]
    assert (fmt["width"], fmt["height"]) == (8, 6)
    np.testing.assert_array_equal(np.frombuffer(bytes(buffer), "<f4").reshape(6, 8), trial["steps"][2]["depth"])


def _rgba_u32(rgba: tuple[int, int, int, int]) -> int:
    """Rerun's packed colour, 0xRRGGBBAA."""
    r, g, b, a = rgba
    return (r << 24) | (g << 16) | (b << 8) | a


def _cut(src: Path, dst: Path, fraction: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def test_truncated_files_are_detected(episode, tmp_path):
    stem, _ = episode
    for fraction in (0.3, 0.9, 0.999):
        cut = _cut(stem.with_suffix(".mcap"), tmp_path / f"cut{fraction}.mcap", fraction)
        with pytest.raises(TruncatedEpisodeError, match="truncated MCAP"):
            read_mcap(cut)
        assert not read_mcap(cut, allow_truncated=True).complete
        cut = _cut(stem.with_suffix(".rrd"), tmp_path / f"cut{fraction}.rrd", fraction)
        with pytest.raises(TruncatedEpisodeError, match="truncated RRD"):
            read_rrd(cut)
        with pytest.raises(EpisodeFileError, match="rrd verify"):
            verify_rrd(cut)
        partial = read_rrd(cut, allow_truncated=True)
        assert not partial.complete and partial.rows  # the whole messages before the cut are read
    (tmp_path / "junk.mcap").write_bytes(b"not an episode at all")
    with pytest.raises(EpisodeFileError, match="not an MCAP file"):
        read_mcap(tmp_path / "junk.mcap")
    (tmp_path / "junk.rrd").write_bytes(b"not an episode at all")
    with pytest.raises(EpisodeFileError, match="not an RRD file"):
        read_rrd(tmp_path / "junk.rrd")


KILLED_TRIAL = """
import os, signal, sys
import numpy as np
from trtm_bench.log import Episode
ep = Episode(sys.argv[1], metadata={"trial": 7}, flush_every=10**9, flush_seconds=1e9)
for s in range(12):
    ep.metrics(s, 0.1 * s, {"coverage": s / 12})
    ep.observation(s, 0.1 * s, np.full((4, 4), 0.6))
    if s == 7:
        ep.flush()
        print("flushed", flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_killed_writer_leaves_files_readable_up_to_last_flush(tmp_path):
    stem = tmp_path / "000007"
    proc = subprocess.run([sys.executable, "-c", KILLED_TRIAL, str(stem)], capture_output=True, text=True,
                          timeout=60, check=False)
    assert proc.returncode == -9 and "flushed" in proc.stdout, proc.stderr
    with pytest.raises(TruncatedEpisodeError):
        read_mcap(stem.with_suffix(".mcap"))
    with pytest.raises(TruncatedEpisodeError):
        read_rrd(stem.with_suffix(".rrd"))
    mcap_info = read_mcap(stem.with_suffix(".mcap"), allow_truncated=True)
    steps = [m["step"] for _, m in mcap_messages(stem.with_suffix(".mcap"), "/metrics", allow_truncated=True)]
    assert steps[:8] == list(range(8)) and len(steps) <= 12  # everything up to the flush, in order
    assert mcap_info.message_counts["/camera/depth"] >= 8
    rrd_info = read_rrd(stem.with_suffix(".rrd"), allow_truncated=True)
    assert 8 <= rrd_info.rows["/metrics/coverage"] <= 12
    verify_rrd(stem.with_suffix(".rrd"), check_footers=False)  # what is there is valid Rerun data


def test_flushed_events_are_on_disk_while_the_episode_is_open(tmp_path):
    stem = tmp_path / "open"
    with Episode(stem, metadata={}, flush_every=10**9, flush_seconds=1e9) as ep:
        for s in range(3):
            ep.metrics(s, 0.1 * s, {"coverage": 0.1})
        ep.flush()
        assert read_mcap(stem.with_suffix(".mcap"), allow_truncated=True).message_counts["/metrics"] == 3
        assert read_rrd(stem.with_suffix(".rrd"), allow_truncated=True).rows["/metrics/coverage"] == 3
    assert read_mcap(stem.with_suffix(".mcap")).complete and read_rrd(stem.with_suffix(".rrd")).complete


def test_writers_are_independent_and_pluggable(tmp_path):
    with Episode(tmp_path / "only_mcap", writers=("mcap",), metadata={"a": 1}) as ep:
        ep.metrics(0, 0.0, {"x": 1.0})
    assert (tmp_path / "only_mcap.mcap").exists() and not (tmp_path / "only_mcap.rrd").exists()

    # Two episodes open at once in one process keep their streams apart.
    first, second = Episode(tmp_path / "a", metadata={}), Episode(tmp_path / "b", metadata={})
    for s in range(3):
        first.metrics(s, 0.1 * s, {"x": 1.0})
    for s in range(5):
        second.metrics(s, 0.1 * s, {"y": 1.0})
    first.close()
    second.close()
    assert read_mcap(tmp_path / "a.mcap").message_counts == {"/episode": 1, "/metrics": 3}
    assert read_mcap(tmp_path / "b.mcap").message_counts == {"/episode": 1, "/metrics": 5}
    assert read_rrd(tmp_path / "a.rrd").rows == {"/metrics/x": 3}
    assert read_rrd(tmp_path / "b.rrd").rows == {"/metrics/y": 5}

    class Collect:
        def __init__(self):
            self.events, self.flushes, self.closed = [], 0, False

        def write(self, event):
            self.events.append(event)

        def flush(self):
            self.flushes += 1

        def close(self):
            self.closed = True

    sink = Collect()
    with Episode(tmp_path / "mem", writers=(sink,), metadata={}, flush_every=2) as ep:
        ep.metrics(0, 0.0, {"x": 1.0})
        ep.joints(0, 0.0, ["a"], [0.5])
        ep.params({"p": np.float32(2.0)})
    assert [type(e).__name__ for e in sink.events] == ["Begin", "Metrics", "Joints", "Params"]
    assert sink.events[3].values == {"p": 2.0} and sink.flushes == 2 and sink.closed


def test_bad_input_is_refused_with_the_field_named(tmp_path):
    with pytest.raises(ValueError, match="unknown episode writer 'hdf5'"):
        Episode(tmp_path / "x", writers=("hdf5",))
    with pytest.raises(ValueError, match="without the .mcap suffix"):
        Episode(tmp_path / "x.mcap")
    with Episode(tmp_path / "bad", metadata={}, urdf=URDF) as ep:
        with pytest.raises(ValueError, match=r"depth_m: expected shape \[\*, \*\]"):
            ep.observation(0, 0.0, np.zeros((2, 2, 2)))
        with pytest.raises(TypeError, match="color: expected uint8"):
            ep.observation(0, 0.0, np.zeros((2, 2)), np.zeros((2, 2, 3), np.uint16))
        with pytest.raises(ValueError, match=r"faces: expected indices in \[0, 3\)"):
            ep.mesh(0, 0.0, "sim", np.zeros((3, 3)), [[0, 1, 3]])
        with pytest.raises(ValueError, match="visible: expected shape"):
            ep.mesh(0, 0.0, "sim", np.zeros((3, 3)), [[0, 1, 2]], np.ones(4, bool))
        with pytest.raises(ValueError, match="groups chosen"):
            ep.groups(0, 0.0, np.zeros((2, 3)), np.ones(2, bool), (0, 5))
        with pytest.raises(ValueError, match="step: expected a non-negative integer"):
            ep.metrics(-1, 0.0, {"x": 1.0})
        with pytest.raises(TypeError, match=r"metrics\['x'\]: expected a number"):
            ep.metrics(0, 0.0, {"x": "high"})
        with pytest.raises(ValueError, match="'wrist' is not a joint of the episode's URDF"):
            ep.joints(0, 0.0, ["wrist"], [0.0])
    with pytest.raises(RuntimeError, match="after close"):
        ep.metrics(0, 0.0, {"x": 1.0})
    with pytest.raises(TypeError, match="metadata: expected JSON-serialisable"):
        Episode(tmp_path / "m", metadata={"f": object()})


def test_episodes_command_lists_them_with_metrics(episode, tmp_path, capsys):
    root = tmp_path / "trials"
    for seed in (1, 2):
        _log(root / "flat" / f"{seed:06d}", _trial(seed), writers=("mcap",))
    _cut(root / "flat" / "000002.mcap", root / "flat" / "000009.mcap", 0.999)
    table = list_episodes(root)
    assert table["episode"].tolist() == ["flat/000001", "flat/000002", "flat/000009"]
    assert table["status"].tolist() == ["complete", "complete", "truncated"]
    assert table["steps"].tolist() == [N_STEPS] * 3
    np.testing.assert_allclose(table["coverage"], [0.8, 0.8, 0.8])
    np.testing.assert_allclose(table["iou"], [0.7, 0.7, 0.7])

    parser = argparse.ArgumentParser(prog="trtm-bench")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["episodes", str(root), "--csv", str(tmp_path / "episodes.csv")])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "flat/000001" in out and "truncated" in out and "coverage" in out
    assert (tmp_path / "episodes.csv").read_text().splitlines()[0] == "episode,status,steps,coverage,iou"
    empty = parser.parse_args(["episodes", str(tmp_path / "trials" / "flat" / "none")])
    with pytest.raises(NotADirectoryError):
        empty.func(empty)


def test_view_command_is_built_and_the_web_viewer_starts_and_stops(episode):
    stem, _ = episode
    rrd = stem.with_suffix(".rrd")
    native = viewer_command(rrd)
    assert Path(native[0]).name == "rerun" and native[-1] == str(rrd) and "--web-viewer" not in native
    parser = argparse.ArgumentParser(prog="trtm-bench")
    register(parser.add_subparsers(dest="command"))
    assert parser.parse_args(["view", str(stem), "--web"]).web

    port = free_port()
    proc = start_viewer(viewer_command(rrd, web=True, web_port=port), stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL)
    try:
        deadline, status = time.monotonic() + 20, None
        while time.monotonic() < deadline and status is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1) as resp:
                    status, page = resp.status, resp.read()
            except OSError:
                assert proc.poll() is None, "the viewer exited before serving"
                time.sleep(0.1)
        assert status == 200 and b"<html" in page.lower()
        assert group_alive(proc.pid)
    finally:
        stop_viewer(proc)
    assert proc.poll() is not None and not group_alive(proc.pid)
