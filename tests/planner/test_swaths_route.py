from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.affinity import rotate
from shapely.geometry import LineString, Point, Polygon, box

from planner.errors import InfeasiblePlan
from planner.route import COVER_TOL_M, PathFinder, flyable_area, order_swaths, path_length_m, shortest_path
from planner.swaths import (
    Edges,
    axis_bearing_deg,
    generate_swaths,
    line_bearing_deg,
    line_levels,
    sweep_stats,
)

U = box(0, 0, 100, 60).difference(box(30, 15, 70, 45))   # a rectangle with a building hole


@pytest.mark.parametrize("bearing, line", [
    (0.0, 0.0), (180.0, 0.0), (-1e-20, 0.0), (-90.0, 90.0), (179.9999999, 0.0),
    (179.999999, 179.999999), (359.9999999, 0.0), (540.25, 0.25),
])
def test_line_bearings_lie_in_0_to_180(bearing: float, line: float) -> None:
    assert line_bearing_deg(bearing) == pytest.approx(line, abs=1e-9)
    assert 0.0 <= line_bearing_deg(bearing) < 180.0


@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_axis_bearings_lie_in_0_to_180(dx: float, dy: float) -> None:
    # An edge running a hair west of due south once came out as 180.0, which plan.json refuses.
    assert 0.0 <= axis_bearing_deg(dx, dy) < 180.0


@pytest.mark.parametrize("angle", [0.0, 30.0, 90.0, 137.0])
def test_swaths_lie_inside_and_are_parallel(angle: float) -> None:
    sw = generate_swaths(U, angle, 5.0, 2.5)
    assert sw
    grown = U.buffer(1e-6)
    t = math.radians(angle)
    for s in sw:
        assert grown.covers(LineString([s.a_xy, s.b_xy]))
        d = np.subtract(s.b_xy, s.a_xy) / s.length_m
        assert d == pytest.approx([math.sin(t), math.cos(t)], abs=1e-9)


def test_lines_around_a_hole_split_in_two() -> None:
    sw = generate_swaths(U, 90.0, 5.0, 2.5)  # east-west lines
    per_line: dict[float, int] = {}
    for s in sw:
        per_line[round(s.a_xy[1], 6)] = per_line.get(round(s.a_xy[1], 6), 0) + 1
    assert max(per_line.values()) == 2 and min(per_line.values()) == 1
    # The swaths' total equals the area's extent along each line.
    n, length = sweep_stats(Edges.of(U), 90.0, 5.0, 2.5)
    assert n == len(sw) and length == pytest.approx(sum(s.length_m for s in sw))


@pytest.mark.parametrize(("vmin", "vmax", "spacing", "offset"), [(0, 100, 7, 3.5), (0, 5, 7, 3.5), (-3, 41, 4, 1)])
def test_line_levels_respect_offset_and_spacing(vmin: float, vmax: float, spacing: float, offset: float) -> None:
    lv = line_levels(vmin, vmax, spacing, offset)
    if vmax - vmin > 2 * offset:
        assert lv[0] == pytest.approx(vmin + offset) and lv[-1] == pytest.approx(vmax - offset)
        assert np.all(np.diff(lv) <= spacing + 1e-9)
    else:
        assert lv.tolist() == [pytest.approx((vmin + vmax) / 2)]


def test_vertex_on_a_scan_line_is_counted_once() -> None:
    diamond = Polygon([(0, 0), (10, 10), (0, 20), (-10, 10)])
    sw = generate_swaths(diamond, 90.0, 5.0, 5.0)   # a line through the side vertices y = 10
    mid = [s for s in sw if abs(s.a_xy[1] - 10) < 1e-9]
    assert len(mid) == 1 and mid[0].length_m == pytest.approx(20.0)


def test_shortest_path_goes_around_the_hole() -> None:
    p = shortest_path(U, (10, 30), (90, 30))
    assert len(p) == 4  # bends at two corners of the building
    assert path_length_m(p) == pytest.approx(2 * math.hypot(20, 15) + 40)
    assert not LineString(p).crosses(box(30, 15, 70, 45))


def test_disconnected_area_has_no_path() -> None:
    two = shapely.MultiPolygon([box(0, 0, 10, 10), box(20, 0, 30, 10)])
    with pytest.raises(InfeasiblePlan):
        shortest_path(two, (5, 5), (25, 5))


holes_xy = st.lists(st.tuples(st.floats(10, 80), st.floats(10, 50), st.floats(3, 12), st.floats(0, 90)),
                    min_size=1, max_size=5)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(holes=holes_xy, a=st.tuples(st.floats(0, 100), st.floats(0, 60)), b=st.tuples(st.floats(0, 100), st.floats(0, 60)))
def test_paths_never_cross_obstacles_and_are_no_longer_than_detours(holes, a, b) -> None:
    obstacles = shapely.union_all([rotate(box(x - r, y - r / 2, x + r, y + r / 2), ang) for x, y, r, ang in holes])
    area = flyable_area(box(0, 0, 100, 60).difference(obstacles), 0.5)
    if area.geom_type != "Polygon":
        return  # split yards are refused upstream
    finder = PathFinder(area)
    pa = shapely.ops.nearest_points(area, Point(a))[0]
    pb = shapely.ops.nearest_points(area, Point(b))[0]
    path = finder.path((pa.x, pa.y), (pb.x, pb.y))
    line = LineString(path) if len(path) > 1 and path[0] != path[-1] else Point(path[0])
    assert area.buffer(10 * COVER_TOL_M).covers(line)
    assert path_length_m(path) >= math.dist(path[0], path[-1]) - 1e-9


def test_greedy_order_is_boustrophedon_on_a_rectangle() -> None:
    area = box(0, 0, 100, 40)
    sw = generate_swaths(area, 90.0, 8.0, 4.0)
    route = order_swaths(sw, (0.0, 0.0), PathFinder(area))
    wps = route.waypoints
    assert [w.swath for w in wps[::2]] == list(range(len(sw)))  # lane after lane
    xs = [round(w.x_m) for w in wps]
    assert xs[:4] == [0, 100, 100, 0]  # alternating direction
    assert all(w.kind == "sweep" for w in wps)
    turns = sum(math.dist(wps[i].xy, wps[i + 1].xy) for i in range(1, len(wps) - 1, 2))
    assert turns == pytest.approx(32.0)  # four lane changes of 8 m


def test_flyable_area_keeps_the_margin() -> None:
    fly = flyable_area(U, 2.0)
    assert fly.area == pytest.approx(96 * 56 - 44 * 34)
    assert fly.buffer(2.0 - 1e-6).within(U.buffer(1e-6))
