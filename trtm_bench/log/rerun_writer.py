"""The episode stream as a Rerun recording (`.rrd`), with a default blueprint.

Entities (`ENTITY_*` name them for readers), every timed one on the `step` (sequence) and `sim_time`
(duration) timelines:
    world                       static ViewCoordinates (right-handed, z up; metres)
    camera/depth                DepthImage, metres (no return -> 0, Rerun's "no data")
    camera/color                Image, RGB
    meshes/<name>               Mesh3D with vertex colours (visible blue, hidden red)
    groups                      Points3D, visible blue / hidden red
    groups/chosen               Points3D, the chosen (grasped) groups
    grippers                    Points3D, labelled open / closed
    robot/...                   the URDF's links (static, from Rerun's URDF loader) when a URDF is given
    robot/transforms            Transform3D per joint and step (named frames of the URDF)
    robot/joint_positions/<j>   Scalars, joint position (rad or m)
    metrics/<name>              Scalars
    episode/metadata            static TextDocument (JSON)
    episode/params              static TextDocument (JSON; later params update earlier keys)

The blueprint shows a 3D scene, the depth view and the metric plots. The file sink is flushed at every
`flush()`; without `close()` the file lacks its footer, which `read_rrd` reports as truncated.
"""

from __future__ import annotations

import json
import tempfile
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.log.events import (
    HIDDEN_RGBA,
    SUFFIXES,
    VISIBLE_RGBA,
    Begin,
    Event,
    Grippers,
    Groups,
    Joints,
    Mesh,
    Metrics,
    Observation,
    Params,
)

APPLICATION_ID = "trtm_bench"
ENTITY_DEPTH = "camera/depth"
ENTITY_COLOR = "camera/color"
ENTITY_MESH_PREFIX = "meshes/"
ENTITY_GROUPS = "groups"
ENTITY_CHOSEN = "groups/chosen"
ENTITY_GRIPPERS = "grippers"
ENTITY_ROBOT = "robot"
ENTITY_JOINT_TF = "robot/transforms"
ENTITY_JOINT_PREFIX = "robot/joint_positions/"
ENTITY_METRIC_PREFIX = "metrics/"
ENTITY_METADATA = "episode/metadata"
ENTITY_PARAMS = "episode/params"
TIMELINE_STEP = "step"
TIMELINE_SIM_TIME = "sim_time"

_GROUP_RADIUS_M = 0.006
_CHOSEN_RADIUS_M = 0.012
_GRIPPER_RADIUS_M = 0.015
_CHOSEN_RGBA = (250, 200, 30, 255)
_CLOSED_RGBA = (40, 40, 40, 255)
_OPEN_RGBA = (220, 220, 60, 255)


def default_blueprint():
    """3D scene (everything but camera and plots), the depth image, and the metric plots."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="scene", origin="/", contents=["+ /**", "- /camera/**", "- /metrics/**",
                                                                   "- /episode/**"]),
            rrb.Vertical(
                rrb.Spatial2DView(name="depth", origin="/camera"),
                rrb.TimeSeriesView(name="metrics", origin="/metrics"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE_STEP),
    )


class RerunWriter:
    """Writes `path_stem.rrd`; knows only the event dataclasses and rerun-sdk.

    Args:
        path_stem: output path without suffix.
        metadata: the episode's metadata (JSON-ready), logged as a static JSON document.
        urdf: URDF text; its links are logged under `robot/` through Rerun's URDF loader.
        recording_id: the recording's id (default: a fresh UUID).
    """

    def __init__(self, path_stem: str | Path, *, metadata: dict[str, Any], urdf: str | None = None,
                 recording_id: str | None = None) -> None:
        import rerun as rr

        self.path = Path(path_stem).with_name(Path(path_stem).name + SUFFIXES["rerun"])
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id or str(uuid.uuid4()))
        # Wall-clock log time would make two runs of one seeded trial differ for no reason.
        self._rec.set_log_time_enabled(False)
        self._rec.save(self.path, default_blueprint=default_blueprint())
        self._rec.send_recording_name(Path(path_stem).name)
        self._params: dict[str, Any] = {}
        self._urdf_tree = None
        self._had_chosen = False
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if urdf is not None:
            self._urdf_tree = self._log_urdf(urdf)

    def _log_urdf(self, urdf: str):
        import rerun as rr

        # Rerun's URDF loader reads a file; the text is the project's, so a private temp copy is fine.
        with tempfile.TemporaryDirectory(prefix="trtm_urdf_") as tmp:
            path = Path(tmp) / "robot.urdf"
            path.write_text(urdf)
            try:
                tree = rr.urdf.UrdfTree.from_file_path(path, entity_path_prefix=ENTITY_ROBOT)
            except Exception as exc:
                raise ValueError(f"urdf: Rerun's URDF loader rejected the robot description ({exc})") from exc
            tree.log_urdf_to_recording(self._rec)
        return tree

    def _at(self, step: int, sim_time: float) -> None:
        self._rec.set_time(TIMELINE_STEP, sequence=step)
        self._rec.set_time(TIMELINE_SIM_TIME, duration=sim_time)

    # -- events ----------------------------------------------------------------------------------
    def write(self, event: Event) -> None:
        """Turn one event into its entities at the event's step and sim_time."""
        import rerun as rr

        rec = self._rec
        if isinstance(event, Begin):
            rec.log(ENTITY_METADATA, rr.TextDocument(json.dumps(event.metadata, indent=2),
                                                     media_type="text/plain"), static=True)
            return
        if isinstance(event, Params):
            self._params.update(event.values)
            rec.log(ENTITY_PARAMS, rr.TextDocument(json.dumps(self._params, indent=2), media_type="text/plain"),
                    static=True)
            return
        self._at(event.step, event.sim_time)
        if isinstance(event, Observation):
            depth = np.where(np.isfinite(event.depth_m), event.depth_m, 0.0).astype(np.float32)
            rec.log(ENTITY_DEPTH, rr.DepthImage(depth, meter=1.0))
            if event.color is not None:
                rec.log(ENTITY_COLOR, rr.Image(event.color, color_model="RGB"))
        elif isinstance(event, Mesh):
            rec.log(ENTITY_MESH_PREFIX + event.name,
                    rr.Mesh3D(vertex_positions=event.vertices, triangle_indices=event.faces,
                              vertex_colors=event.vertex_colors()))
        elif isinstance(event, Groups):
            colors = np.where(event.visible[:, None], np.array(VISIBLE_RGBA, np.uint8), np.array(HIDDEN_RGBA, np.uint8))
            rec.log(ENTITY_GROUPS, rr.Points3D(event.positions, colors=colors, radii=_GROUP_RADIUS_M))
            if event.chosen:
                rec.log(ENTITY_CHOSEN, rr.Points3D(event.positions[list(event.chosen)], colors=_CHOSEN_RGBA,
                                                   radii=_CHOSEN_RADIUS_M,
                                                   labels=[f"group {i}" for i in event.chosen]))
                self._had_chosen = True
            elif self._had_chosen:
                rec.log(ENTITY_CHOSEN, rr.Clear(recursive=False))
                self._had_chosen = False
        elif isinstance(event, Grippers):
            colors = [_CLOSED_RGBA if c else _OPEN_RGBA for c in event.closed.tolist()]
            labels = [f"gripper {i} {'closed' if c else 'open'}" for i, c in enumerate(event.closed.tolist())]
            rec.log(ENTITY_GRIPPERS, rr.Points3D(event.positions, colors=colors, radii=_GRIPPER_RADIUS_M,
                                                 labels=labels))
        elif isinstance(event, Joints):
            self._joints(event)
        elif isinstance(event, Metrics):
            for name, value in event.values.items():
                rec.log(ENTITY_METRIC_PREFIX + name, rr.Scalars([value]))
        else:
            raise TypeError(f"RerunWriter: unknown event {type(event).__name__}")

    def _joints(self, ev: Joints) -> None:
        import rerun as rr

        for name, q in zip(ev.names, ev.positions.tolist()):
            self._rec.log(ENTITY_JOINT_PREFIX + name, rr.Scalars([q]))
        if self._urdf_tree is None:
            return
        for name, q in zip(ev.names, ev.positions.tolist()):
            joint = self._urdf_tree.get_joint_by_name(name)
            if joint is None:
                known = [j.name for j in self._urdf_tree.joints()]
                raise ValueError(f"joints: {name!r} is not a joint of the episode's URDF (it has {known})")
            if joint.joint_type == "fixed":
                continue
            # clamp=False: show the pose the trial asked for; limit violations are reported, not hidden.
            self._rec.log(ENTITY_JOINT_TF, joint.compute_transform(q, clamp=False))

    # -- file ------------------------------------------------------------------------------------
    def flush(self) -> None:
        """Push everything logged so far through the batcher into the file."""
        self._rec.flush(timeout_sec=30.0)

    def close(self) -> None:
        """Flush and close the file sink, which writes the RRD footer (the file is then complete)."""
        if self._rec is not None:
            self._rec.flush(timeout_sec=30.0)
            self._rec.disconnect()
            self._rec = None
