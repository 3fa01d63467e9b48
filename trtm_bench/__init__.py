"""trtm-bench: template-based reconstruction and target-oriented manipulation of crumpled cloths."""

from __future__ import annotations

__version__ = "0.1.0"
