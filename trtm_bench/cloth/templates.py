"""Cloth templates: regular grids of vertices with faces, springs and keypoints.

Every template is one or more layers of a `rows x cols` grid, vertex index
`layer * rows * cols + row * cols + col`, with x growing with the column and y with the row,
centred on the origin (the authors' order: x = -1 + 0.1 col, y = -1 + 0.1 row in template units).
Keeping the grid structure lets the simulator solve springs by slicing instead of gather/scatter.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

import numpy as np

# Keypoint names in the authors' vertex order (corners, edge midpoints, centre; row-major).
KEYPOINT_NAMES = (
    "corner_bl", "mid_bottom", "corner_br",
    "mid_left", "centre", "mid_right",
    "corner_tl", "mid_top", "corner_tr",
)


@dataclass(frozen=True)
class ClothTemplate:
    """A flat rest mesh on a regular grid.

    Args:
        name: the template's name.
        rows, cols: grid resolution (vertices along y and x).
        size_x, size_y: side lengths in metres.
        layers: 1 for a sheet, 2 for a two-layer body (layer 1 lies on top of layer 0).
        layer_gap: rest distance between the layers, m (the cloth thickness).
        seams: for two layers, which boundary sides are sewn: any of "left", "right", "top", "bottom".
        neck_fraction: fraction of the top seam left open in the middle (a neck hole).
    """

    name: str
    rows: int
    cols: int
    size_x: float
    size_y: float
    layers: int = 1
    layer_gap: float = 0.005
    seams: tuple[str, ...] = ()
    neck_fraction: float = 0.0

    def __post_init__(self) -> None:
        if self.rows < 3 or self.cols < 3:
            raise ValueError(f"template {self.name}: rows and cols must be >= 3, got {self.rows}x{self.cols}")
        if self.layers not in (1, 2):
            raise ValueError(f"template {self.name}: layers must be 1 or 2, got {self.layers}")
        if self.size_x <= 0 or self.size_y <= 0:
            raise ValueError(f"template {self.name}: sizes must be > 0, got {self.size_x} x {self.size_y}")

    # --- geometry -----------------------------------------------------------------------------
    @property
    def n_grid(self) -> int:
        return self.rows * self.cols

    @property
    def n_vertices(self) -> int:
        return self.layers * self.n_grid

    @property
    def spacing(self) -> tuple[float, float]:
        """Rest edge lengths (dx along columns, dy along rows), m."""
        return self.size_x / (self.cols - 1), self.size_y / (self.rows - 1)

    @property
    def longest_edge(self) -> float:
        """The longest canonical edge, m (registration scales the image by it)."""
        return max(self.size_x, self.size_y)

    @property
    def area(self) -> float:
        """Rest area of all layers, m^2."""
        return self.layers * self.size_x * self.size_y

    @cached_property
    def vertices_rest(self) -> np.ndarray:
        """Flat rest positions centred on the origin, layer 0 at z = 0: `[V, 3]` float64."""
        xs = np.linspace(-self.size_x / 2, self.size_x / 2, self.cols)
        ys = np.linspace(-self.size_y / 2, self.size_y / 2, self.rows)
        gx, gy = np.meshgrid(xs, ys)  # [rows, cols]
        layer = np.stack([gx, gy, np.zeros_like(gx)], axis=-1).reshape(-1, 3)
        out = [layer + np.array([0.0, 0.0, k * self.layer_gap]) for k in range(self.layers)]
        return np.concatenate(out, axis=0)

    def index(self, row: int | np.ndarray, col: int | np.ndarray, layer: int | np.ndarray = 0) -> np.ndarray:
        """Vertex index of grid position(s)."""
        return np.asarray(layer) * self.n_grid + np.asarray(row) * self.cols + np.asarray(col)

    @cached_property
    def grid_coords(self) -> np.ndarray:
        """`[V, 3]` int: (layer, row, col) of every vertex."""
        idx = np.arange(self.n_vertices)
        return np.stack([idx // self.n_grid, (idx % self.n_grid) // self.cols, idx % self.cols], axis=1)

    # --- topology -----------------------------------------------------------------------------
    @cached_property
    def faces(self) -> np.ndarray:
        """Triangles, counter-clockwise seen from +z: `[F, 3]` int64 (2 per grid quad per layer)."""
        r, c = np.meshgrid(np.arange(self.rows - 1), np.arange(self.cols - 1), indexing="ij")
        r, c = r.ravel(), c.ravel()
        out = []
        for k in range(self.layers):
            v00, v01 = self.index(r, c, k), self.index(r, c + 1, k)
            v10, v11 = self.index(r + 1, c, k), self.index(r + 1, c + 1, k)
            tri = np.stack([np.stack([v00, v01, v11], 1), np.stack([v00, v11, v10], 1)], axis=1)
            out.append(tri.reshape(-1, 3))
        return np.concatenate(out, axis=0).astype(np.int64)

    @cached_property
    def structural_edges(self) -> np.ndarray:
        """Grid edges along rows and columns: `[E, 2]` int64 (840 for 21x21)."""
        out = []
        for k in range(self.layers):
            r, c = np.meshgrid(np.arange(self.rows), np.arange(self.cols - 1), indexing="ij")
            out.append(np.stack([self.index(r, c, k).ravel(), self.index(r, c + 1, k).ravel()], 1))
            r, c = np.meshgrid(np.arange(self.rows - 1), np.arange(self.cols), indexing="ij")
            out.append(np.stack([self.index(r, c, k).ravel(), self.index(r + 1, c, k).ravel()], 1))
        return np.concatenate(out, axis=0).astype(np.int64)

    @cached_property
    def shear_edges(self) -> np.ndarray:
        """Both diagonals of every quad: `[E, 2]` int64."""
        out = []
        for k in range(self.layers):
            r, c = np.meshgrid(np.arange(self.rows - 1), np.arange(self.cols - 1), indexing="ij")
            out.append(np.stack([self.index(r, c, k).ravel(), self.index(r + 1, c + 1, k).ravel()], 1))
            out.append(np.stack([self.index(r, c + 1, k).ravel(), self.index(r + 1, c, k).ravel()], 1))
        return np.concatenate(out, axis=0).astype(np.int64)

    @cached_property
    def bending_edges(self) -> np.ndarray:
        """Skip-one pairs along rows and columns (the ends of each bending stencil): `[E, 2]` int64."""
        out = []
        for k in range(self.layers):
            r, c = np.meshgrid(np.arange(self.rows), np.arange(self.cols - 2), indexing="ij")
            out.append(np.stack([self.index(r, c, k).ravel(), self.index(r, c + 2, k).ravel()], 1))
            r, c = np.meshgrid(np.arange(self.rows - 2), np.arange(self.cols), indexing="ij")
            out.append(np.stack([self.index(r, c, k).ravel(), self.index(r + 2, c, k).ravel()], 1))
        return np.concatenate(out, axis=0).astype(np.int64)

    @cached_property
    def edges(self) -> np.ndarray:
        """Unique undirected mesh edges (triangle sides): `[E, 2]` int64."""
        f = self.faces
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=0)
        e = np.sort(e, axis=1)
        return np.unique(e, axis=0)

    @cached_property
    def stitches(self) -> np.ndarray:
        """Pairs (layer-0 vertex, layer-1 vertex) sewn together: `[S, 2]` int64 (empty for sheets)."""
        if self.layers == 1 or not self.seams:
            return np.zeros((0, 2), dtype=np.int64)
        rows, cols = [], []
        if "left" in self.seams:
            rows += list(range(self.rows)); cols += [0] * self.rows
        if "right" in self.seams:
            rows += list(range(self.rows)); cols += [self.cols - 1] * self.rows
        if "bottom" in self.seams:
            rows += [0] * self.cols; cols += list(range(self.cols))
        if "top" in self.seams:
            half_open = int(round(self.neck_fraction * (self.cols - 1) / 2))
            centre = (self.cols - 1) / 2
            for c in range(self.cols):
                if abs(c - centre) >= half_open or half_open == 0:
                    rows.append(self.rows - 1); cols.append(c)
        pairs = sorted(set(zip(rows, cols)))
        r = np.array([p[0] for p in pairs]); c = np.array([p[1] for p in pairs])
        return np.stack([self.index(r, c, 0), self.index(r, c, 1)], axis=1).astype(np.int64)

    @cached_property
    def keypoints(self) -> np.ndarray:
        """The 9 keypoint vertex indices in the authors' order (on the top layer): `[9]` int64.

        For the 21x21 square: 0, 10, 20, 210, 220, 230, 420, 430, 440.
        """
        top = self.layers - 1
        rr = [0, self.rows // 2, self.rows - 1]
        cc = [0, self.cols // 2, self.cols - 1]
        return np.array([self.index(r, c, top) for r in rr for c in cc], dtype=np.int64)

    @cached_property
    def corners(self) -> np.ndarray:
        """The 4 corner vertex indices of the top layer (bl, br, tl, tr): `[4]` int64."""
        return self.keypoints[[0, 2, 6, 8]]


def at_scale(template: ClothTemplate, scale: float) -> ClothTemplate:
    """The template's grid at `scale` of its size: the flat shape of a cloth whose rest size is `scale` of the
    template's (`ClothParams.rest_scale`), what the manipulation metrics measure that cloth against (its own
    flat area and folds of its own size); `template` itself at 1."""
    if scale == 1.0:
        return template
    return dataclasses.replace(template, size_x=template.size_x * scale, size_y=template.size_y * scale)


def square(side: float = 0.30, resolution: int = 21, name: str = "template_square") -> ClothTemplate:
    """The paper's template square: `resolution x resolution` vertices, `side` metres."""
    return ClothTemplate(name=name, rows=resolution, cols=resolution, size_x=side, size_y=side)


def rectangle(size_x: float = 0.30, size_y: float = 0.20, spacing: float = 0.015,
              name: str = "rectangle") -> ClothTemplate:
    """A rectangle with grid spacing close to `spacing` in both directions."""
    cols = max(3, int(round(size_x / spacing)) + 1)
    rows = max(3, int(round(size_y / spacing)) + 1)
    return ClothTemplate(name=name, rows=rows, cols=cols, size_x=size_x, size_y=size_y)


def shirt(size_x: float = 0.30, size_y: float = 0.40, spacing: float = 0.015, thickness: float = 0.006,
          name: str = "shirt") -> ClothTemplate:
    """A two-layer shirt-like body: front on back, sewn at the sides and shoulders, open hem and neck."""
    cols = max(3, int(round(size_x / spacing)) + 1)
    rows = max(3, int(round(size_y / spacing)) + 1)
    return ClothTemplate(name=name, rows=rows, cols=cols, size_x=size_x, size_y=size_y, layers=2,
                         layer_gap=thickness, seams=("left", "right", "top"), neck_fraction=0.35)


# The cloths of the paper's Table 1 (sizes from the release README; the rectangle's from the paper's Fig. 6
# caption, 0.20 m x 0.30 m, which its flat real image bears out: 481 x 339 px at the registration's 480 px
# for the long side, i.e. 0.30 x 0.21 m, where the release README's 0.25 m would give 400 px).
TEMPLATES = {
    "template_square": lambda: square(0.30, 21, "template_square"),
    "smaller_square": lambda: square(0.25, 21, "smaller_square"),
    "larger_square": lambda: square(0.40, 21, "larger_square"),
    "rectangle": lambda: rectangle(0.30, 0.20, 0.015, "rectangle"),
    "shirt": lambda: shirt(0.30, 0.40, 0.015, 0.006, "shirt"),
}


def get_template(name: str) -> ClothTemplate:
    """Return a named template of Table 1's cloths."""
    try:
        return TEMPLATES[name]()
    except KeyError:
        raise ValueError(f"unknown template {name!r}; expected one of {sorted(TEMPLATES)}") from None
