"""One episode -> MCAP (Foxglove schemas) and Rerun (.rrd), from the same event stream.

`Episode` (in `events`) checks and forwards every event; `mcap_writer` and `rerun_writer` each turn
the stream into one file and know nothing of each other; `read` reads both back; `cli` adds the
`view` and `episodes` commands.
"""

from __future__ import annotations

from trtm_bench.log.events import (
    HIDDEN_RGBA,
    SUFFIXES,
    VISIBLE_RGBA,
    WRITERS,
    Begin,
    Episode,
    Event,
    Grippers,
    Groups,
    Joints,
    Mesh,
    Metrics,
    Observation,
    Params,
    Writer,
)

__all__ = [
    "HIDDEN_RGBA",
    "SUFFIXES",
    "VISIBLE_RGBA",
    "WRITERS",
    "Begin",
    "Episode",
    "Event",
    "Grippers",
    "Groups",
    "Joints",
    "Mesh",
    "Metrics",
    "Observation",
    "Params",
    "Writer",
]
