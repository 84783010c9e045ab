"""The static world of a synthetic scene: a street grid and what stands along it, as 2D rasters.

A city of axis-aligned streets (one or two lanes per direction, right-hand traffic) crossing at
intersections, flanked by sidewalks; between them blocks of buildings, parks with trees and bushes,
or parking lots (other flat ground). Street furniture: lamp poles and street trees along the kerbs,
barriers on some kerbs, bins and benches ('others'), and construction zones that close a lane with
traffic cones and barriers. Every cell of the rasters stores a ground class and at most one standing
object: its class and its bottom and top heights above the ground.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["LANE_WIDTH", "NONE", "StaticWorld", "Street", "generate_world"]

LANE_WIDTH = 3.5
NONE = 17  # no standing object in a cell (the free class)
OTHERS, BARRIER, CONSTRUCTION, CONE, ROAD, OTHER_FLAT, SIDEWALK, TERRAIN, MANMADE, VEGETATION = (
    0,
    1,
    5,
    8,
    11,
    12,
    13,
    14,
    15,
    16,
)


@dataclass(frozen=True)
class Street:
    """One straight street of the synthetic town: its axis, centre line, width and lanes."""

    axis: int  # 0: runs along x (at constant y = coord); 1: runs along y (at constant x = coord)
    coord: float  # position of the centre line, metres
    lanes: int  # lanes per direction
    sidewalk: float  # sidewalk width, metres

    @property
    def half_width(self) -> float:
        return self.lanes * LANE_WIDTH


@dataclass
class StaticWorld:
    """Rasters over a square world (cell (i, j) covers x0 + i * res .. , y0 + j * res ..)."""

    size: float
    res: float
    streets: list[Street]
    ground: np.ndarray  # (N, N) uint8 ground class
    obj_class: np.ndarray  # (N, N) uint8 class of the standing object, NONE if none
    obj_bottom: np.ndarray  # (N, N) float32 metres above the ground
    obj_top: np.ndarray  # (N, N) float32
    parked: list[tuple[float, float, float, int]] = field(default_factory=list)  # x, y, yaw, class: stationary agents
    closed_lanes: list[tuple[Street, int, float, float]] = field(default_factory=list)  # street, side, from, to

    @property
    def origin(self) -> float:
        return -self.size / 2

    def cells(self, lo: float, hi: float) -> slice:
        """The raster index range covering world coordinates [lo, hi) along one axis."""
        n = self.ground.shape[0]
        return slice(
            int(np.clip((lo - self.origin) / self.res, 0, n)), int(np.clip((hi - self.origin) / self.res, 0, n))
        )

    def cell(self, coord: float) -> int:
        """The raster index of a world coordinate."""
        return int(np.clip((coord - self.origin) / self.res, 0, self.ground.shape[0] - 1))

    def paint(
        self,
        x: tuple[float, float],
        y: tuple[float, float],
        *,
        ground: int | None = None,
        obj: int | None = None,
        bottom: float = 0.0,
        top: float = 0.0,
    ) -> None:
        """Fill the axis-aligned rectangle x[0]..x[1], y[0]..y[1] with a ground class and/or an object."""
        sx, sy = self.cells(*x), self.cells(*y)
        if ground is not None:
            self.ground[sx, sy] = ground
        if obj is not None:
            self.obj_class[sx, sy], self.obj_bottom[sx, sy], self.obj_top[sx, sy] = obj, bottom, top

    def disk(self, cx: float, cy: float, radius: float, obj: int, bottom: float, top: float) -> None:
        sx, sy = self.cells(cx - radius, cx + radius), self.cells(cy - radius, cy + radius)
        xs = self.origin + (np.arange(sx.start, sx.stop) + 0.5) * self.res
        ys = self.origin + (np.arange(sy.start, sy.stop) + 0.5) * self.res
        inside = (xs[:, None] - cx) ** 2 + (ys[None, :] - cy) ** 2 <= radius**2
        for layer, value in ((self.obj_class, obj), (self.obj_bottom, bottom), (self.obj_top, top)):
            view = layer[sx, sy]
            view[inside] = value


def _street_coords(rng: np.random.Generator, size: float) -> list[float]:
    coords, c = [], -size / 2 + rng.uniform(20, 50)
    while c < size / 2 - 20:
        coords.append(c)
        c += rng.uniform(55, 95)
    return coords


def _tree(world: StaticWorld, rng: np.random.Generator, x: float, y: float, scale: float = 1.0) -> None:
    canopy = rng.uniform(1.5, 3.2) * scale
    bottom = rng.uniform(1.6, 3.0)
    world.disk(x, y, canopy, VEGETATION, bottom, bottom + rng.uniform(3.0, 6.0))
    world.paint((x - 0.25, x + 0.25), (y - 0.25, y + 0.25), obj=VEGETATION, bottom=0.0, top=bottom + 0.5)


def _fill_block(world: StaticWorld, rng: np.random.Generator, x: tuple[float, float], y: tuple[float, float]) -> None:
    """Buildings, a park or a parking lot between four sidewalks."""
    (x0, x1), (y0, y1) = x, y
    if x1 - x0 < 8 or y1 - y0 < 8:
        return
    kind = rng.choice(["buildings", "park", "parking", "mixed"], p=[0.45, 0.2, 0.15, 0.2])
    if kind in ("buildings", "mixed"):
        for side in range(4):  # a row of buildings along each edge, set back from the sidewalk
            along = (x0, x1) if side < 2 else (y0, y1)
            pos = along[0] + rng.uniform(0, 4)
            while pos < along[1] - 6:
                width = rng.uniform(8, 28)
                depth, setback, height = rng.uniform(8, 20), rng.uniform(0.5, 4), rng.uniform(5, 25)
                end = min(pos + width, along[1])
                if side == 0:
                    world.paint((pos, end), (y0 + setback, y0 + setback + depth), obj=MANMADE, top=height)
                elif side == 1:
                    world.paint((pos, end), (y1 - setback - depth, y1 - setback), obj=MANMADE, top=height)
                elif side == 2:
                    world.paint((x0 + setback, x0 + setback + depth), (pos, end), obj=MANMADE, top=height)
                else:
                    world.paint((x1 - setback - depth, x1 - setback), (pos, end), obj=MANMADE, top=height)
                pos = end + rng.uniform(2, 10)
    if kind in ("park", "mixed"):
        for _ in range(int((x1 - x0) * (y1 - y0) / rng.uniform(60, 150))):
            px, py = rng.uniform(x0 + 3, x1 - 3), rng.uniform(y0 + 3, y1 - 3)
            if world.obj_class[world.cell(px), world.cell(py)] != NONE:
                continue
            if rng.random() < 0.6:
                _tree(world, rng, px, py)
            else:
                w = rng.uniform(1, 4)
                world.paint((px, px + w), (py, py + rng.uniform(0.8, 2)), obj=VEGETATION, top=rng.uniform(0.4, 1.6))
    if kind == "parking":
        lot_x, lot_y = (x0 + 2, x1 - 2), (y0 + 2, y1 - 2)
        world.paint(lot_x, lot_y, ground=OTHER_FLAT)
        for px in np.arange(lot_x[0] + 2, lot_x[1] - 2, 2.8):  # two rows of stalls
            for py in (lot_y[0] + 3.0, lot_y[1] - 3.0):
                if rng.random() < 0.55:
                    world.parked.append((float(px), float(py), np.pi / 2, int(rng.choice([4, 4, 4, 10]))))


def generate_world(rng: np.random.Generator, size: float = 420.0, res: float = 0.2) -> StaticWorld:
    """A random static world; deterministic given the generator's state."""
    n = round(size / res)
    world = StaticWorld(
        size=size,
        res=res,
        streets=[],
        ground=np.full((n, n), TERRAIN, np.uint8),
        obj_class=np.full((n, n), NONE, np.uint8),
        obj_bottom=np.zeros((n, n), np.float32),
        obj_top=np.zeros((n, n), np.float32),
    )
    for axis in (0, 1):
        for coord in _street_coords(rng, size):
            lanes = int(rng.choice([1, 2], p=[0.55, 0.45]))
            world.streets.append(Street(axis, coord, lanes, float(rng.uniform(2.0, 4.0))))
    lo, hi = -size / 2, size / 2
    for st in world.streets:  # sidewalks first, then every road over them
        band = (st.coord - st.half_width - st.sidewalk, st.coord + st.half_width + st.sidewalk)
        world.paint((lo, hi), band, ground=SIDEWALK) if st.axis == 0 else world.paint(band, (lo, hi), ground=SIDEWALK)
    for st in world.streets:
        band = (st.coord - st.half_width, st.coord + st.half_width)
        world.paint((lo, hi), band, ground=ROAD) if st.axis == 0 else world.paint(band, (lo, hi), ground=ROAD)

    xs = sorted((s for s in world.streets if s.axis == 1), key=lambda s: s.coord)
    ys = sorted((s for s in world.streets if s.axis == 0), key=lambda s: s.coord)
    edges_x = (
        [lo]
        + [e for s in xs for e in (s.coord - s.half_width - s.sidewalk, s.coord + s.half_width + s.sidewalk)]
        + [hi]
    )
    edges_y = (
        [lo]
        + [e for s in ys for e in (s.coord - s.half_width - s.sidewalk, s.coord + s.half_width + s.sidewalk)]
        + [hi]
    )
    for i in range(0, len(edges_x), 2):
        for j in range(0, len(edges_y), 2):
            _fill_block(world, rng, (edges_x[i], edges_x[i + 1]), (edges_y[j], edges_y[j + 1]))

    for st in world.streets:
        _furnish(world, rng, st)
    return world


def _furnish(world: StaticWorld, rng: np.random.Generator, st: Street) -> None:
    """Poles, street trees, bins, barriers along both kerbs of a street, and maybe a construction zone."""
    lo, hi = -world.size / 2, world.size / 2
    crossings = sorted(o.coord for o in world.streets if o.axis != st.axis)

    def near_crossing(a: float) -> bool:
        return any(abs(a - c) < 14 for c in crossings)

    def put(a: float, b: tuple[float, float], **kw: float) -> None:  # a: along the street, b: across
        width = kw.pop("width", 0.4)
        span = (a - width / 2, a + width / 2)
        world.paint(span, b, **kw) if st.axis == 0 else world.paint(b, span, **kw)  # type: ignore[arg-type]

    for side in (-1, 1):
        kerb = st.coord + side * st.half_width
        near, far = sorted((kerb + side * 0.3, kerb + side * 0.7))
        for a in np.arange(lo + rng.uniform(0, 25), hi, rng.uniform(18, 30)):
            if not near_crossing(a):
                put(a, (near, far), obj=MANMADE, top=rng.uniform(5.5, 8.0))  # a lamp pole
        if rng.random() < 0.5:
            for a in np.arange(lo + rng.uniform(0, 12), hi, rng.uniform(9, 16)):
                middle = kerb + side * (st.sidewalk * 0.6 + 0.3)
                if not near_crossing(a) and rng.random() < 0.7:
                    x, y = (a, middle) if st.axis == 0 else (middle, a)
                    _tree(world, rng, x, y, scale=0.8)
        for a in rng.uniform(lo, hi, size=int(world.size / 40)):
            if not near_crossing(a):
                inner = kerb + side * (st.sidewalk - 0.8)
                put(a, tuple(sorted((inner, inner + side * 0.6))), obj=OTHERS, top=rng.uniform(0.6, 1.2), width=0.6)
        if rng.random() < 0.35:  # a run of barriers on the kerb
            start = rng.uniform(lo, hi - 40)
            for a in np.arange(start, start + rng.uniform(10, 35), 0.4):
                if not near_crossing(a):
                    put(a, tuple(sorted((kerb, kerb + side * 0.4))), obj=BARRIER, top=1.0)
    if st.lanes == 2 and rng.random() < 0.5:  # close the outer lane on one side for a stretch
        side = int(rng.choice([-1, 1]))
        gaps = [(a + 15, b - 15) for a, b in zip([lo, *crossings], [*crossings, hi]) if b - a > 60]
        if gaps:
            a0, a1 = gaps[int(rng.integers(len(gaps)))]
            start = rng.uniform(a0, a1 - 30)
            stop = start + rng.uniform(20, 30)
            lane_edge, outer = st.coord + side * LANE_WIDTH, st.coord + side * 2 * LANE_WIDTH
            for a in np.arange(start, stop, 3.0):
                put(a, (lane_edge - 0.2, lane_edge + 0.2), obj=CONE, top=0.7)
            put(start, tuple(sorted((lane_edge, outer))), obj=BARRIER, top=1.0, width=0.6)
            middle, across = (start + stop) / 2, st.coord + side * 1.5 * LANE_WIDTH
            x, y = (middle, across) if st.axis == 0 else (across, middle)
            world.parked.append((x, y, 0.0 if st.axis == 0 else np.pi / 2, CONSTRUCTION))
            world.closed_lanes.append((st, side, float(start), float(stop)))
