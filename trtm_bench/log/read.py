"""Read episode files back: what channels/entities they hold, how many messages, and the values.

Both readers stream (a file is never loaded whole) and both tell a complete file from a truncated one:
a writer that was killed leaves no MCAP footer / no RRD end-of-stream footer. Reading such a file
raises `TruncatedEpisodeError` unless `allow_truncated=True`, in which case everything up to the last
complete record (the writer's last flush, at worst) is read and `complete` is False.

    ep = read_mcap("data/trials/dual_arm/flat/000003.mcap")
    ep.message_counts["/metrics"]; ep.attachments["robot.urdf"]
    for log_time_ns, msg in mcap_messages(path, "/camera/depth"): msg.width, msg.data   # protobuf
    rec = read_rrd("data/trials/dual_arm/flat/000003.rrd")
    rec.rows["/metrics/coverage"]; rrd_values(path, "/metrics/coverage", "Scalars:scalars")
"""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trtm_bench.errors import InputError

MCAP_MAGIC = b"\x89MCAP0\r\n"
RRD_MAGIC = b"RRF2"
# RRD stream framing (rerun 0.2x-0.4x): 4-byte FourCC + 4-byte version + 4-byte options, then
# messages of (kind: u64 LE, length: u64 LE, payload); kind 0 is End and its payload the footer.
_RRD_STREAM_HEADER = 12
_RRD_MSG_HEADER = 16
_RRD_KIND_END = 0


class EpisodeFileError(InputError):
    """An episode file that is not what it should be (wrong format, unreadable records)."""


class TruncatedEpisodeError(EpisodeFileError):
    """An episode file that ends early: its writer did not close it (killed, crashed, disk full)."""


# ---------------------------------------------------------------------------------------------
# MCAP
# ---------------------------------------------------------------------------------------------
@dataclass
class McapEpisode:
    """What an MCAP episode holds.

    channels: topic -> schema name ("foxglove.RawImage", or the JSON schema's name); message_counts:
    topic -> messages read; attachments: name -> bytes; metadata: record name -> {key: value};
    complete: the file has its footer (False only with allow_truncated=True on a truncated file).
    """

    path: Path
    complete: bool
    channels: dict[str, str] = field(default_factory=dict)
    encodings: dict[str, str] = field(default_factory=dict)
    message_counts: dict[str, int] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def n_messages(self) -> int:
        return sum(self.message_counts.values())


def _mcap_complete(path: Path) -> bool:
    """True when the file starts and ends with the MCAP magic (the footer was written)."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC[: len(head)] or not head:
            raise EpisodeFileError(f"{path}: not an MCAP file (expected the magic {MCAP_MAGIC!r} at its start)")
        if size < 2 * len(MCAP_MAGIC):
            return False
        fh.seek(size - len(MCAP_MAGIC))
        return fh.read() == MCAP_MAGIC


def _mcap_damage() -> tuple[type[BaseException], ...]:
    """What the MCAP reader raises on damaged bytes: bad records, CRC mismatches, chunks that do not
    decompress (zstd, lz4), strings that are not UTF-8, lengths past any sane size."""
    from mcap.exceptions import McapError

    kinds: list[type[BaseException]] = [McapError, EOFError, struct.error, ValueError, OverflowError, MemoryError]
    try:
        import zstandard

        kinds.append(zstandard.ZstdError)
    except ImportError:
        pass
    kinds.append(RuntimeError)  # lz4.frame's decompression errors
    return tuple(kinds)


def _mcap_records(path: Path, allow_truncated: bool) -> Iterator[Any]:
    """Every record of the file in order (chunks opened), stopping cleanly at a truncation if allowed.

    In a file without its footer, a record that ends early or whose length is past any size (the
    chunk a killed writer had open still has its placeholder length) is the truncation; anything else
    wrong (a CRC mismatch, a chunk that does not decompress) is damage and raises `EpisodeFileError`
    naming the file, what is wrong and where, footer or not.
    """
    from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
    from mcap.stream_reader import StreamReader

    complete = _mcap_complete(path)
    if not complete and not allow_truncated:
        raise TruncatedEpisodeError(
            f"{path}: truncated MCAP (no footer: the writer did not close the file); "
            f"pass allow_truncated=True to read it up to its last complete chunk")
    with open(path, "rb") as fh:
        reader = StreamReader(fh, validate_crcs=True)
        try:
            yield from reader.records
        except _mcap_damage() as exc:
            if not complete and isinstance(exc, (EndOfFile, EOFError, struct.error, RecordLengthLimitExceeded)):
                return  # the partial chunk at the end of a truncated file: everything before it has been read
            raise EpisodeFileError(f"{path}: unreadable MCAP record ending before byte {fh.tell()} "
                                   f"({type(exc).__name__}: {exc})") from exc


def read_mcap(path: str | Path, *, allow_truncated: bool = False) -> McapEpisode:
    """The channels, message counts, attachments and metadata of an MCAP episode (streamed)."""
    from mcap.records import Attachment, Channel, Message, Metadata, Schema, Statistics

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such MCAP episode")
    complete = _mcap_complete(path)
    ep = McapEpisode(path=path, complete=complete)
    schemas: dict[int, str] = {}
    topics: dict[int, str] = {}
    stats_count: int | None = None
    for rec in _mcap_records(path, allow_truncated):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, Channel):
            topics[rec.id] = rec.topic
            ep.channels[rec.topic] = schemas.get(rec.schema_id, "")
            ep.encodings[rec.topic] = rec.message_encoding
            ep.message_counts.setdefault(rec.topic, 0)
        elif isinstance(rec, Message):
            if rec.channel_id not in topics:
                raise EpisodeFileError(f"{path}: message on channel {rec.channel_id} before its channel record")
            ep.message_counts[topics[rec.channel_id]] += 1
        elif isinstance(rec, Attachment):
            ep.attachments[rec.name] = bytes(rec.data)
        elif isinstance(rec, Metadata):
            ep.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Statistics):
            stats_count = rec.message_count
    if complete and stats_count is not None and stats_count != ep.n_messages:
        raise EpisodeFileError(f"{path}: summary counts {stats_count} messages but the data section holds "
                               f"{ep.n_messages}")
    return ep


class _ProtobufDecoder:
    """Protobuf message classes built from the FileDescriptorSets the file carries (no generated code)."""

    def __init__(self) -> None:
        self._classes: dict[int, Any] = {}

    def decode(self, schema: Any, data: bytes) -> Any:
        cls = self._classes.get(schema.id)
        if cls is None:
            from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            self._classes[schema.id] = cls
        return cls.FromString(data)


def mcap_messages(path: str | Path, topic: str, *, allow_truncated: bool = False) -> Iterator[tuple[int, Any]]:
    """(log_time ns, message) for each message on `topic`, in file order.

    JSON channels give dicts; protobuf channels (Foxglove schemas) give protobuf messages decoded with
    the schema stored in the file (fields by name: `msg.width`, `msg.entities[0].triangles`).
    """
    from mcap.records import Channel, Message, Schema

    path = Path(path)
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    decoder = _ProtobufDecoder()
    seen = False
    for rec in _mcap_records(path, allow_truncated):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
            seen = seen or rec.topic == topic
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                raise EpisodeFileError(f"{path}: message on channel {rec.channel_id} before its channel record")
            if ch.topic != topic:
                continue
            if ch.message_encoding == "json":
                try:
                    msg = json.loads(rec.data)
                except ValueError as exc:  # not UTF-8, or not JSON
                    raise EpisodeFileError(f"{path}: topic {topic}: message at log time {rec.log_time} ns is not "
                                           f"JSON ({exc})") from exc
                yield rec.log_time, msg
            elif ch.message_encoding == "protobuf":
                if ch.schema_id not in schemas:
                    raise EpisodeFileError(f"{path}: topic {topic}: schema {ch.schema_id} missing")
                try:
                    msg = decoder.decode(schemas[ch.schema_id], rec.data)
                except Exception as exc:  # protobuf's DecodeError and descriptor errors, on the file's bytes
                    raise EpisodeFileError(f"{path}: topic {topic}: message at log time {rec.log_time} ns does not "
                                           f"decode as {schemas[ch.schema_id].name} ({exc})") from exc
                yield rec.log_time, msg
            else:
                raise EpisodeFileError(f"{path}: topic {topic}: unsupported message encoding {ch.message_encoding!r}")
    if not seen:
        raise KeyError(f"{path}: no channel {topic!r}")


# ---------------------------------------------------------------------------------------------
# RRD
# ---------------------------------------------------------------------------------------------
@dataclass
class RrdEpisode:
    """What an RRD episode holds.

    rows: entity path -> temporal rows (one per log call); static: entity paths with static data;
    components: entity path -> component columns; timelines: timeline names used;
    complete: the file has its end-of-stream footer.
    """

    path: Path
    complete: bool
    application_id: str = ""
    recording_id: str = ""
    has_blueprint: bool = False
    rows: dict[str, int] = field(default_factory=dict)
    static: set[str] = field(default_factory=set)
    components: dict[str, set[str]] = field(default_factory=dict)
    timelines: set[str] = field(default_factory=set)

    @property
    def entities(self) -> set[str]:
        return set(self.rows) | self.static


def _rrd_scan(path: Path) -> tuple[int, bool]:
    """(bytes of complete messages from the start, whether the End message with its footer is there)."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(_RRD_STREAM_HEADER)
        if len(head) < len(RRD_MAGIC) or head[: len(RRD_MAGIC)] != RRD_MAGIC:
            raise EpisodeFileError(f"{path}: not an RRD file (expected {RRD_MAGIC!r} at its start)")
        if len(head) < _RRD_STREAM_HEADER:
            return 0, False
        offset = _RRD_STREAM_HEADER
        while offset + _RRD_MSG_HEADER <= size:
            fh.seek(offset)
            kind, length = struct.unpack("<QQ", fh.read(_RRD_MSG_HEADER))
            end = offset + _RRD_MSG_HEADER + length
            if end > size:
                return offset, False
            if kind == _RRD_KIND_END:
                return end, True
            offset = end
        return offset, False


@contextmanager
def _rrd_readable(path: Path, allow_truncated: bool) -> Iterator[tuple[Path, bool]]:
    """A path Rerun can read: the file itself, or a copy of its complete messages if it is truncated."""
    good, complete = _rrd_scan(path)
    if complete:
        yield path, True
        return
    if not allow_truncated:
        raise TruncatedEpisodeError(
            f"{path}: truncated RRD (no end-of-stream footer: the writer did not close the file; "
            f"{good} of {path.stat().st_size} bytes are whole messages); "
            f"pass allow_truncated=True to read it up to its last complete message")
    if good <= _RRD_STREAM_HEADER:
        raise TruncatedEpisodeError(f"{path}: truncated RRD with no complete message")
    with tempfile.TemporaryDirectory(prefix="trtm_rrd_") as tmp:
        copy = Path(tmp) / path.name
        with open(path, "rb") as src, open(copy, "wb") as dst:
            remaining = good
            while remaining:
                block = src.read(min(remaining, 1 << 20))
                dst.write(block)
                remaining -= len(block)
        yield copy, False


def _rrd_reader(path: Path):
    import rerun.chunk as rrc

    with warnings.catch_warnings():
        # A footer-less file is reported by read_rrd itself; Rerun's own warning would only repeat it.
        warnings.filterwarnings("ignore", message=".*no footer.*")
        return rrc.RrdReader(path)


def read_rrd(path: str | Path, *, allow_truncated: bool = False) -> RrdEpisode:
    """The entities, row counts, components and timelines of an RRD episode (chunks streamed)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such RRD episode")
    with _rrd_readable(path, allow_truncated) as (readable, complete):
        reader = _rrd_reader(readable)
        recordings = reader.recordings()
        if not recordings:
            raise EpisodeFileError(f"{path}: RRD holds no recording")
        ep = RrdEpisode(path=path, complete=complete, application_id=recordings[0].application_id,
                        recording_id=recordings[0].recording_id, has_blueprint=bool(reader.blueprints()))
        for chunk in reader.stream():
            entity = chunk.entity_path
            batch = chunk.to_record_batch()
            names = set(batch.schema.names)
            timelines = set(chunk.timeline_names)
            comps = names - timelines - {"rerun.controls.RowId"}
            ep.components.setdefault(entity, set()).update(comps)
            if chunk.is_static:
                ep.static.add(entity)
            else:
                ep.rows[entity] = ep.rows.get(entity, 0) + chunk.num_rows
                ep.timelines |= timelines
    return ep


def rrd_values(path: str | Path, entity: str, component: str, *,
               allow_truncated: bool = False) -> list[tuple[int | None, float | None, Any]]:
    """(step, sim_time s, value) for every row of `entity` holding `component`, sorted by step.

    `component` is Rerun's column name, e.g. "Scalars:scalars", "Mesh3D:vertex_positions",
    "Points3D:positions". Static rows have step and sim_time None. Values are Python lists as Arrow
    gives them.
    """
    path = Path(path)
    out: list[tuple[int | None, float | None, Any]] = []
    with _rrd_readable(path, allow_truncated) as (readable, _):
        for chunk in _rrd_reader(readable).stream():
            if chunk.entity_path != entity:
                continue
            batch = chunk.to_record_batch()
            if component not in batch.schema.names:
                continue
            values = batch.column(component).to_pylist()
            steps = batch.column("step").to_pylist() if "step" in batch.schema.names else [None] * len(values)
            if "sim_time" in batch.schema.names:
                times = [None if t is None else t.total_seconds() for t in batch.column("sim_time").to_pylist()]
            else:
                times = [None] * len(values)
            out.extend(zip(steps, times, values))
    if not out:
        raise KeyError(f"{path}: no {component!r} on entity {entity!r}")
    return sorted(out, key=lambda r: -1 if r[0] is None else r[0])


def rerun_cli() -> str:
    """The `rerun` executable next to this Python (the venv's), or the one on PATH."""
    here = Path(sys.executable).with_name("rerun")
    if here.exists():
        return str(here)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the `rerun` command (rerun-sdk's CLI) is not installed")
    return found


def verify_rrd(path: str | Path, *, check_footers: bool = True, timeout_s: float = 60.0) -> str:
    """Run `rerun rrd verify` on the file; return its report, raise EpisodeFileError if it fails."""
    path = Path(path)
    proc = subprocess.run([rerun_cli(), "rrd", "verify", f"--check-footers={str(check_footers).lower()}",
                           str(path)], check=False, capture_output=True, text=True, timeout=timeout_s)
    report = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise EpisodeFileError(f"{path}: `rerun rrd verify` failed: {report}")
    return report
