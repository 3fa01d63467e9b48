"""The episode stream as an MCAP file in Foxglove's schemas (opens in Foxglove as it is).

Topics (`TOPICS` names them for readers):
    /camera/depth       foxglove.RawImage   32FC1, metres, frame "camera"
    /camera/color       foxglove.RawImage   rgb8
    /meshes/<name>      foxglove.SceneUpdate one entity, a triangle list with per-vertex colours
                                           (visible blue, hidden red)
    /groups             foxglove.PointCloud  x, y, z float32 m; visible, chosen uint8
    /grippers           foxglove.SceneUpdate one sphere per gripper (closed: dark, open: light)
    /tf                 foxglove.FrameTransforms world -> gripper_<i>
    /joint_states       foxglove.JointStates
    /metrics            JSON trtm_bench.Metrics {step, sim_time, values: {name: float | null}}
    /episode            JSON trtm_bench.Episode {kind: "metadata" | "params", values: {...}}
The episode metadata is also an MCAP metadata record named "episode" (values as JSON text) and the
URDF, when given, the attachment "robot.urdf".

Log time of every message is the event's `sim_time` in nanoseconds, so Foxglove's time axis is
simulated time. Chunks are zstd-compressed and closed at every `flush()`: a killed writer leaves a
file whose flushed chunks `trtm_bench.log.read.read_mcap(..., allow_truncated=True)` recovers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.log.events import (
    SUFFIXES,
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

TOPIC_DEPTH = "/camera/depth"
TOPIC_COLOR = "/camera/color"
TOPIC_MESH_PREFIX = "/meshes/"
TOPIC_GROUPS = "/groups"
TOPIC_GRIPPERS = "/grippers"
TOPIC_TF = "/tf"
TOPIC_JOINTS = "/joint_states"
TOPIC_METRICS = "/metrics"
TOPIC_EPISODE = "/episode"
URDF_ATTACHMENT = "robot.urdf"
METADATA_NAME = "episode"
WORLD_FRAME = "world"
CAMERA_FRAME = "camera"

METRICS_SCHEMA_NAME = "trtm_bench.Metrics"
EPISODE_SCHEMA_NAME = "trtm_bench.Episode"
_METRICS_SCHEMA = {
    "title": METRICS_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "step": {"type": "integer"},
        "sim_time": {"type": "number", "description": "seconds"},
        "values": {"type": "object", "additionalProperties": {"type": ["number", "null"]}},
    },
}
_EPISODE_SCHEMA = {
    "title": EPISODE_SCHEMA_NAME,
    "type": "object",
    "properties": {"kind": {"type": "string", "enum": ["metadata", "params"]}, "values": {"type": "object"}},
}
_CLOSED_RGBA = (0.15, 0.15, 0.15, 1.0)
_OPEN_RGBA = (0.85, 0.85, 0.2, 1.0)
_GRIPPER_DIAMETER_M = 0.03


def _ns(sim_time: float) -> int:
    return round(sim_time * 1e9)


def _nan_to_none(obj: Any) -> Any:
    """JSON has no NaN: a NaN metric is written as null."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj


class McapWriter:
    """Writes `path_stem.mcap`; knows only the event dataclasses and foxglove-sdk.

    Args:
        path_stem: output path without suffix.
        metadata: the episode's metadata (JSON-ready), written as a metadata record.
        urdf: URDF text, attached as "robot.urdf".
        chunk_size: target uncompressed chunk bytes; a chunk also ends at every flush.
    """

    def __init__(self, path_stem: str | Path, *, metadata: dict[str, Any], urdf: str | None = None,
                 chunk_size: int = 1 << 20) -> None:
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        self.path = Path(path_stem).with_name(Path(path_stem).name + SUFFIXES["mcap"])
        # A context of its own: two episodes open in one process never share a channel.
        self._ctx = foxglove.Context()
        self._writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=self._ctx,
                                          writer_options=MCAPWriteOptions(chunk_size=chunk_size))
        self._channels: dict[str, Any] = {}
        if urdf is not None:
            self._writer.attach(log_time=0, create_time=0, name=URDF_ATTACHMENT, media_type="application/xml",
                                data=urdf.encode())
        self._writer.write_metadata(METADATA_NAME, {k: json.dumps(_nan_to_none(v)) for k, v in metadata.items()})

    # -- channels, made on first use -------------------------------------------------------------
    def _channel(self, topic: str, kind: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove
            from foxglove import channels as fc

            if kind == "json":
                schema = _METRICS_SCHEMA if topic == TOPIC_METRICS else _EPISODE_SCHEMA
                ch = foxglove.Channel(topic, schema=schema, context=self._ctx)
            else:
                ch = getattr(fc, f"{kind}Channel")(topic, context=self._ctx)
            self._channels[topic] = ch
        return ch

    # -- events ----------------------------------------------------------------------------------
    def write(self, event: Event) -> None:
        """Turn one event into its messages."""
        if isinstance(event, Begin):
            self._json(TOPIC_EPISODE, {"kind": "metadata", "values": event.metadata}, 0)
        elif isinstance(event, Params):
            self._json(TOPIC_EPISODE, {"kind": "params", "values": event.values}, 0)
        elif isinstance(event, Observation):
            self._observation(event)
        elif isinstance(event, Mesh):
            self._mesh(event)
        elif isinstance(event, Groups):
            self._groups(event)
        elif isinstance(event, Grippers):
            self._grippers(event)
        elif isinstance(event, Joints):
            self._joints(event)
        elif isinstance(event, Metrics):
            self._json(TOPIC_METRICS, {"step": event.step, "sim_time": event.sim_time, "values": event.values},
                       _ns(event.sim_time))
        else:
            raise TypeError(f"McapWriter: unknown event {type(event).__name__}")

    def _json(self, topic: str, msg: dict[str, Any], log_time: int) -> None:
        self._channel(topic, "json").log(_nan_to_none(msg), log_time=log_time)

    @staticmethod
    def _stamp(sim_time: float):
        from foxglove.messages import Timestamp

        ns = _ns(sim_time)
        return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def _observation(self, ev: Observation) -> None:
        from foxglove.messages import RawImage

        h, w = ev.depth_m.shape
        t = _ns(ev.sim_time)
        self._channel(TOPIC_DEPTH, "RawImage").log(
            RawImage(timestamp=self._stamp(ev.sim_time), frame_id=CAMERA_FRAME, width=w, height=h,
                     encoding="32FC1", step=4 * w, data=ev.depth_m.astype("<f4").tobytes()), log_time=t)
        if ev.color is not None:
            self._channel(TOPIC_COLOR, "RawImage").log(
                RawImage(timestamp=self._stamp(ev.sim_time), frame_id=CAMERA_FRAME, width=w, height=h,
                         encoding="rgb8", step=3 * w, data=ev.color.tobytes()), log_time=t)

    def _mesh(self, ev: Mesh) -> None:
        from foxglove.messages import Color, Point3, SceneEntity, SceneUpdate, TriangleListPrimitive

        points = [Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in ev.vertices]
        rgba = ev.vertex_colors()
        if rgba is None:
            tri = TriangleListPrimitive(points=points, color=Color(r=0.7, g=0.7, b=0.7, a=1.0),
                                        indices=ev.faces.reshape(-1).tolist())
        else:
            colors = [Color(r=r / 255, g=g / 255, b=b / 255, a=a / 255) for r, g, b, a in rgba.tolist()]
            tri = TriangleListPrimitive(points=points, colors=colors, indices=ev.faces.reshape(-1).tolist())
        entity = SceneEntity(timestamp=self._stamp(ev.sim_time), frame_id=WORLD_FRAME, id=ev.name, triangles=[tri])
        self._channel(TOPIC_MESH_PREFIX + ev.name, "SceneUpdate").log(SceneUpdate(entities=[entity]),
                                                                      log_time=_ns(ev.sim_time))

    def _groups(self, ev: Groups) -> None:
        from foxglove.messages import PackedElementField, PackedElementFieldNumericType, PointCloud

        n = len(ev.positions)
        record = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("visible", "u1"), ("chosen", "u1")])
        record["x"], record["y"], record["z"] = ev.positions.T
        record["visible"] = ev.visible
        if ev.chosen:
            record["chosen"][list(ev.chosen)] = 1
        f32, u8 = PackedElementFieldNumericType.Float32, PackedElementFieldNumericType.Uint8
        fields = [PackedElementField(name="x", offset=0, type=f32), PackedElementField(name="y", offset=4, type=f32),
                  PackedElementField(name="z", offset=8, type=f32),
                  PackedElementField(name="visible", offset=12, type=u8),
                  PackedElementField(name="chosen", offset=13, type=u8)]
        self._channel(TOPIC_GROUPS, "PointCloud").log(
            PointCloud(timestamp=self._stamp(ev.sim_time), frame_id=WORLD_FRAME, point_stride=record.itemsize,
                       fields=fields, data=record.tobytes()), log_time=_ns(ev.sim_time))

    def _grippers(self, ev: Grippers) -> None:
        from foxglove.messages import (
            Color,
            FrameTransform,
            FrameTransforms,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            SpherePrimitive,
            Vector3,
        )

        t = _ns(ev.sim_time)
        spheres, transforms = [], []
        d = _GRIPPER_DIAMETER_M
        for i, (p, shut) in enumerate(zip(ev.positions.tolist(), ev.closed.tolist())):
            r, g, b, a = _CLOSED_RGBA if shut else _OPEN_RGBA
            spheres.append(SpherePrimitive(pose=Pose(position=Vector3(x=p[0], y=p[1], z=p[2]),
                                                     orientation=Quaternion(x=0, y=0, z=0, w=1)),
                                           size=Vector3(x=d, y=d, z=d), color=Color(r=r, g=g, b=b, a=a)))
            transforms.append(FrameTransform(timestamp=self._stamp(ev.sim_time), parent_frame_id=WORLD_FRAME,
                                             child_frame_id=f"gripper_{i}",
                                             translation=Vector3(x=p[0], y=p[1], z=p[2]),
                                             rotation=Quaternion(x=0, y=0, z=0, w=1)))
        entity = SceneEntity(timestamp=self._stamp(ev.sim_time), frame_id=WORLD_FRAME, id="grippers",
                             spheres=spheres)
        self._channel(TOPIC_GRIPPERS, "SceneUpdate").log(SceneUpdate(entities=[entity]), log_time=t)
        self._channel(TOPIC_TF, "FrameTransforms").log(FrameTransforms(transforms=transforms), log_time=t)

    def _joints(self, ev: Joints) -> None:
        from foxglove.messages import JointState, JointStates

        joints = [JointState(name=n, position=float(q)) for n, q in zip(ev.names, ev.positions.tolist())]
        self._channel(TOPIC_JOINTS, "JointStates").log(
            JointStates(timestamp=self._stamp(ev.sim_time), joints=joints), log_time=_ns(ev.sim_time))

    # -- file ------------------------------------------------------------------------------------
    def flush(self) -> None:
        """End the current chunk and push it to disk: everything so far survives a kill."""
        self._writer.flush()

    def close(self) -> None:
        """Write the summary and footer (the file is then complete)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
