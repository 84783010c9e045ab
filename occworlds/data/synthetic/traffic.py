"""Moving things in a synthetic scene: routes along lanes and sidewalks, and a 10 Hz simulation.

Vehicles (cars, trucks with or without trailers, buses, motorcycles) drive on lanes with right-hand
traffic and turn left, right or go straight at intersections along quarter-circle arcs; bicycles
ride along the kerb; pedestrians walk on sidewalks and cross at intersections. Speeds follow a
target speed limited by curvature (2.5 m/s^2 lateral), by the agent ahead (a 1.2 s headway) and by
stops at intersections; acceleration is bounded (+2 / -6 m/s^2). The ego is one of the vehicles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .world import LANE_WIDTH, StaticWorld, Street

__all__ = ["AgentTrack", "Route", "build_route", "simulate"]

DT = 0.1  # simulation step, s
STEPS_PER_FRAME = 5  # frames at 2 Hz

# class -> (length, width, height) means and spreads, target speed range (m/s)
KINDS = {
    "car": (4, (4.5, 1.9, 1.6), (0.4, 0.1, 0.15), (6.0, 11.0)),
    "truck": (10, (7.5, 2.5, 3.0), (1.5, 0.1, 0.4), (5.0, 9.0)),
    "bus": (3, (11.5, 2.8, 3.3), (1.0, 0.1, 0.2), (4.0, 8.0)),
    "motorcycle": (6, (2.1, 0.8, 1.5), (0.2, 0.1, 0.1), (7.0, 12.0)),
    "bicycle": (2, (1.8, 0.6, 1.7), (0.1, 0.05, 0.1), (3.0, 5.0)),
    "pedestrian": (7, (0.6, 0.6, 1.75), (0.1, 0.1, 0.1), (0.9, 1.6)),
    "trailer": (9, (8.0, 2.5, 3.5), (1.5, 0.1, 0.3), (0.0, 0.0)),
}


def side_of(axis: int, direction: int) -> int:
    """Which side of a street's centre line right-hand traffic heading `direction` keeps to."""
    return -direction if axis == 0 else direction


def unit(axis: int, direction: int) -> np.ndarray:
    return np.array([direction, 0.0]) if axis == 0 else np.array([0.0, direction])


@dataclass
class Route:
    """A path sampled every ~0.25 m with its arclength, speed limits and intersection positions."""

    points: np.ndarray  # (N, 2)
    s: np.ndarray  # (N,) cumulative arclength
    nodes: list[float] = field(default_factory=list)  # arclength of each intersection passed
    turns: list[str] = field(default_factory=list)  # the choice made at each

    def at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Positions (..., 2) and headings (...) at arclength s (clamped to the path)."""
        s = np.clip(s, 0.0, self.s[-1])
        x, y = np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])
        ahead = np.clip(s + 0.5, 0.0, self.s[-1])
        behind = np.clip(s - 0.5, 0.0, self.s[-1])
        dx = np.interp(ahead, self.s, self.points[:, 0]) - np.interp(behind, self.s, self.points[:, 0])
        dy = np.interp(ahead, self.s, self.points[:, 1]) - np.interp(behind, self.s, self.points[:, 1])
        return np.stack([x, y], -1), np.arctan2(dy, dx)

    def speed_limit(self, lateral_accel: float = 2.5, decel: float = 3.0) -> np.ndarray:
        """(N,) the highest speed that keeps the lateral acceleration bounded, braking ahead of curves."""
        heading = np.unwrap(np.arctan2(*np.gradient(self.points, axis=0).T[::-1]))
        ds = np.gradient(self.s).clip(1e-3)
        curvature = np.abs(np.gradient(heading)) / ds
        limit = np.sqrt(lateral_accel / np.maximum(curvature, 1e-4))
        for i in range(len(limit) - 2, -1, -1):  # decelerate before curves
            limit[i] = min(limit[i], np.sqrt(limit[i + 1] ** 2 + 2 * decel * ds[i]))
        return limit


def _arc(center: np.ndarray, start: np.ndarray, end: np.ndarray, step: float = 0.25) -> np.ndarray:
    a0 = np.arctan2(*(start - center)[::-1])
    a1 = np.arctan2(*(end - center)[::-1])
    sweep = np.angle(np.exp(1j * (a1 - a0)))
    radius = np.linalg.norm(start - center)
    n = max(int(abs(sweep) * radius / step), 2)
    angles = a0 + sweep * np.linspace(0, 1, n)
    return center + radius * np.stack([np.cos(angles), np.sin(angles)], -1)


def build_route(
    world: StaticWorld,
    rng: np.random.Generator,
    street: Street,
    direction: int,
    along: float,
    length: float,
    offset: Callable[[Street, int, str], float],
    turn_radius: Callable[[str], float],
    turn_p: tuple[float, float, float] = (0.6, 0.2, 0.2),
    first_turn: str | None = None,
) -> Route:
    """A route from `along` on `street` heading `direction`, for at least `length` metres.

    `offset(street, direction, next_turn)` gives the across-coordinate of the line followed (a lane,
    a kerb, a sidewalk); `turn_radius(turn)` the radius of left and right turns; `turn_p` the odds of
    straight / left / right at each intersection (`first_turn` forces the first one).
    """
    points: list[np.ndarray] = []
    nodes, turns = [], []
    total = 0.0
    lo, hi = -world.size / 2 + 5, world.size / 2 - 5

    def point(st: Street, along_: float, across: float) -> np.ndarray:
        return np.array([along_, across]) if st.axis == 0 else np.array([across, along_])

    turn = first_turn or str(rng.choice(["straight", "left", "right"], p=turn_p))
    while total < length:
        crossings = sorted(
            (o for o in world.streets if o.axis != street.axis and (o.coord - along) * direction > 15.0),
            key=lambda o: (o.coord - along) * direction,
        )
        across_in = offset(street, direction, turn)
        if not crossings:  # drive to the edge of the world
            end = hi if direction > 0 else lo
            seg = np.linspace(along, end, max(int(abs(end - along) / 0.25), 2))
            points.append(np.stack([point(street, a, across_in) for a in seg]))
            break
        cross = crossings[0]
        heading_in = unit(street.axis, direction)
        if turn == "straight":
            new_street, new_direction = street, direction
        else:
            new_street = cross
            left = turn == "left"
            # rotate the heading by +-90 degrees: left is counter-clockwise
            out = np.array([-heading_in[1], heading_in[0]]) if left else np.array([heading_in[1], -heading_in[0]])
            new_direction = int(np.sign(out[new_street.axis]))
        next_turn = str(rng.choice(["straight", "left", "right"], p=turn_p))
        if turn == "straight":  # through the intersection, changing lane for the next turn on the way
            end = cross.coord + direction * (cross.half_width + cross.sidewalk + 2.0)
            count = max(int(abs(end - along) / 0.25), 2)
            acrosses = np.linspace(across_in, offset(street, direction, next_turn), count)
            points.append(np.stack([point(street, a, c) for a, c in zip(np.linspace(along, end, count), acrosses)]))
            nodes.append(total + abs(cross.coord - along))
            along = end
        else:
            across_out = offset(new_street, new_direction, next_turn)
            corner = point(street, across_out, across_in)  # where the two followed lines cross
            radius = turn_radius(turn)
            heading_out = unit(new_street.axis, new_direction)
            t1, t2 = corner - radius * heading_in, corner + radius * heading_out
            start_along = t1[street.axis]
            seg = np.linspace(along, start_along, max(int(abs(start_along - along) / 0.25), 2))
            points.append(np.stack([point(street, a, across_in) for a in seg]))
            points.append(_arc(t1 + radius * heading_out, t1, t2))
            nodes.append(total + abs(start_along - along) + radius * np.pi / 4)
            street, direction, along = new_street, new_direction, float(t2[new_street.axis])
        turns.append(turn)
        total = sum(len(p) for p in points) * 0.25
        turn = next_turn
        if not lo < along < hi:
            break
    pts = np.concatenate(points)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    pts = pts[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return Route(pts, s, nodes, turns)


@dataclass
class AgentTrack:
    """One agent over a scene's frames (the ego included)."""

    cls: int  # Occ3D class id
    size: tuple[float, float, float]  # length, width, height
    xy: np.ndarray  # (T, 2) world positions at the frames
    yaw: np.ndarray  # (T,) headings


def _lane_offset(world: StaticWorld) -> Callable[[Street, int, str], float]:
    def offset(st: Street, direction: int, next_turn: str) -> float:
        closed = any(c[0] == st and c[1] == side_of(st.axis, direction) for c in world.closed_lanes)
        lane = 0 if (next_turn == "left" or closed or st.lanes == 1) else st.lanes - 1
        return st.coord + side_of(st.axis, direction) * (lane + 0.5) * LANE_WIDTH

    return offset


def _kerb_offset(st: Street, direction: int, _: str) -> float:
    return st.coord + side_of(st.axis, direction) * (st.half_width - 0.8)


def _sidewalk_offset(st: Street, direction: int, _: str) -> float:
    return st.coord + side_of(st.axis, direction) * (st.half_width + st.sidewalk / 2)


def _sample_size(rng: np.random.Generator, kind: str) -> tuple[float, float, float]:
    _, mean, spread, _ = KINDS[kind]
    return tuple(float(max(m + rng.normal() * s, 0.3)) for m, s in zip(mean, spread))  # type: ignore[return-value]


def simulate(
    world: StaticWorld, rng: np.random.Generator, frames: int, ego_first_turn: str
) -> tuple[AgentTrack, list[AgentTrack]]:
    """Simulate one scene: the ego's track and every other agent's (moving and parked)."""
    steps = (frames - 1) * STEPS_PER_FRAME + 1
    x_streets = [s for s in world.streets if s.axis == 0]
    lanes = _lane_offset(world)
    turn_radius = {"left": 11.0, "right": 6.5}

    # The ego: a vehicle near the centre of the world, on a street along x.
    ego_street = x_streets[int(np.argmin([abs(s.coord) for s in x_streets]))]
    ego_dir = int(rng.choice([-1, 1]))
    ego_start = float(rng.uniform(-30, 30))
    ego_route = build_route(
        world,
        rng,
        ego_street,
        ego_dir,
        ego_start,
        320.0,
        lanes,
        turn_radius.get,
        turn_p=(0.4, 0.3, 0.3),
        first_turn=ego_first_turn,
    )

    routes: list[Route | None] = [ego_route]
    agents = [("car", (4.08, 1.85, 1.56), float(rng.uniform(5.0, 9.5)), 12.0, None)]  # kind, size, v, s0, leader
    centre = ego_route.points[: len(ego_route.points) // 2]

    def spawn_point() -> tuple[Street, int, float]:
        anchor = centre[int(rng.integers(len(centre)))]
        street = world.streets[int(rng.integers(len(world.streets)))]
        across = anchor[1 - street.axis]
        if abs(street.coord - across) > 90:  # keep to streets near the ego's path
            street = min(
                world.streets, key=lambda st: abs(st.coord - anchor[1 - st.axis]) + 1000 * (st.axis != street.axis)
            )
        return street, int(rng.choice([-1, 1])), float(anchor[street.axis] + rng.uniform(-90, 90))

    for _ in range(int(rng.integers(28, 46))):
        kind = str(rng.choice(["car", "truck", "bus", "motorcycle", "bicycle"], p=[0.62, 0.1, 0.07, 0.09, 0.12]))
        street, direction, along = spawn_point()
        offset = _kerb_offset if kind == "bicycle" else lanes
        route = build_route(world, rng, street, direction, along, 260.0, offset, turn_radius.get)
        size = _sample_size(rng, kind)
        lo_v, hi_v = KINDS[kind][3]
        start = float(rng.uniform(12, max(route.s[-1] / 3, 13)))
        routes.append(route)
        agents.append((kind, size, float(rng.uniform(lo_v, hi_v)), start, None))
        if kind == "truck" and rng.random() < 0.35:
            t_size = _sample_size(rng, "trailer")
            routes.append(route)
            agents.append(("trailer", t_size, 0.0, start - (size[0] + t_size[0]) / 2 - 0.6, len(agents) - 1))
    for _ in range(int(rng.integers(15, 35))):
        street, direction, along = spawn_point()
        route = build_route(
            world, rng, street, direction, along, 60.0, _sidewalk_offset, lambda _: 1.0, turn_p=(0.7, 0.15, 0.15)
        )
        lo_v, hi_v = KINDS["pedestrian"][3]
        routes.append(route)
        agents.append(
            (
                "pedestrian",
                _sample_size(rng, "pedestrian"),
                float(rng.uniform(lo_v, hi_v)),
                float(rng.uniform(0, max(route.s[-1] / 2, 1))),
                None,
            )
        )

    n = len(agents)
    kinds = [a[0] for a in agents]
    sizes = np.array([a[1] for a in agents])
    v_target = np.array([a[2] for a in agents])
    s = np.array([a[3] for a in agents], dtype=np.float64)
    leader = [a[4] for a in agents]
    v = v_target * rng.uniform(0.3, 1.0, n)
    limits = [r.speed_limit() for r in routes]  # type: ignore[union-attr]
    stop_timer = np.zeros(n)
    stopped_at: list[set[int]] = [set() for _ in range(n)]
    pedestrian = np.array([k == "pedestrian" for k in kinds])
    xy = np.zeros((steps, n, 2))
    yaw = np.zeros((steps, n))
    for step in range(steps):
        for a in range(n):
            xy[step, a], yaw[step, a] = routes[a].at(s[a])  # type: ignore[union-attr]
        heading = np.stack([np.cos(yaw[step]), np.sin(yaw[step])], -1)
        rel = xy[step][None] - xy[step][:, None]  # (n, n, 2): b relative to a
        ahead = (rel * heading[:, None]).sum(-1)
        lateral = np.abs(rel[..., 0] * heading[:, None, 1] - rel[..., 1] * heading[:, None, 0])
        blocking = (ahead > 0) & (lateral < (sizes[:, None, 1] + sizes[None, :, 1]) / 2 + 0.4)
        np.fill_diagonal(blocking, False)
        blocking &= ~pedestrian[:, None] | pedestrian[None, :]  # pedestrians only mind pedestrians
        for a, b in ((i, leader[i]) for i in range(n) if leader[i] is not None):
            blocking[a, b] = False  # a trailer never waits for its truck
        gap = np.where(blocking, ahead - (sizes[:, None, 0] + sizes[None, :, 0]) / 2, np.inf).min(1)
        for a in range(n):
            if leader[a] is not None:  # a trailer rides behind its truck
                continue
            route = routes[a]
            desired = min(v_target[a], float(np.interp(s[a], route.s, limits[a])))  # type: ignore[union-attr]
            desired = min(desired, max(0.0, (gap[a] - 2.0) / 1.2))
            for k, node in enumerate(route.nodes):  # type: ignore[union-attr]
                if 3.0 < node - s[a] < 9.0 and k not in stopped_at[a]:
                    stopped_at[a].add(k)
                    if rng.random() < (0.15 if pedestrian[a] else 0.3):
                        stop_timer[a] = rng.uniform(1.5, 5.0)
            if stop_timer[a] > 0:
                stop_timer[a] -= DT
                desired = 0.0
            v[a] = float(np.clip(desired, v[a] - 6.0 * DT, v[a] + 2.0 * DT))
            s[a] += v[a] * DT
        for a in range(n):
            if leader[a] is not None:
                b = leader[a]
                s[a] = s[b] - (sizes[a, 0] + sizes[b, 0]) / 2 - 0.6
    keep = slice(0, steps, STEPS_PER_FRAME)
    tracks = [
        AgentTrack(KINDS[kinds[a]][0], tuple(sizes[a]), xy[keep, a].copy(), yaw[keep, a].copy()) for a in range(n)
    ]
    for x, y, heading, cls in world.parked:  # stationary vehicles
        kind = {4: "car", 10: "truck", 5: "car"}.get(cls, "car")
        size = _sample_size(rng, kind) if cls != 5 else (6.0, 2.8, 3.0)
        tracks.append(AgentTrack(cls, size, np.tile([x, y], (frames, 1)), np.full(frames, heading)))
    return tracks[0], tracks[1:]
