from __future__ import annotations

import pytest

from planner.errors import ParameterError, YardError
from planner.geojson_io import parse_yard
from planner.model import Battery, Plan
from planner.pipeline import PlanOptions, candidate_angles, plan_yard
from tests.planner.yardgen import ORIGIN


def _yard(rects: list[tuple[float, float, float, float]], nofly: list[tuple[float, float, float, float]] = (),
          multi: bool = False) -> dict:
    def ring(r: tuple[float, float, float, float]) -> list[list[float]]:
        x0, y0, x1, y1 = r
        lon, lat = ORIGIN.to_wgs84([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0])
        return [[float(a), float(b)] for a, b in zip(lon, lat)]
    geom = ({"type": "MultiPolygon", "coordinates": [[ring(r)] for r in rects]} if multi
            else {"type": "Polygon", "coordinates": [ring(rects[0])]})
    feats = [{"type": "Feature", "properties": {"role": "yard"}, "geometry": geom}]
    feats += [{"type": "Feature", "properties": {"role": "no-fly"},
               "geometry": {"type": "Polygon", "coordinates": [ring(r)]}} for r in nofly]
    return {"type": "FeatureCollection", "features": feats}


def test_long_thin_yard_is_swept_along_its_length() -> None:
    yard = parse_yard(_yard([(0, 0, 300, 40)]))
    plan = plan_yard(yard)
    # About east-west lanes (across would be 0°): the dock legs and how many lanes the 40 m
    # width takes with the edge slack decide the exact tilt.
    assert abs(plan.angle_deg - 90.0) <= 10.0
    for angle in (0.0, 90.0):
        assert plan.length_m <= plan_yard(yard, PlanOptions(angle_deg=angle)).length_m


def test_automatic_angle_beats_forced_ones() -> None:
    yard = parse_yard(_yard([(0, 0, 150, 90)], nofly=[(40, 30, 70, 60)]))
    auto = plan_yard(yard)
    for angle in (0.0, 30.0, 45.0, 60.0, 120.0):
        forced = plan_yard(yard, PlanOptions(angle_deg=angle))
        assert forced.angle_deg == angle
        assert auto.length_m <= forced.length_m * 1.001


def test_candidate_angles_include_edge_directions() -> None:
    from shapely.geometry import Polygon
    tilted = Polygon([(0, 0), (100, 17.6327), (90, 74), (-10, 56)])
    angles = candidate_angles(tilted)
    assert len(angles) > 180 and any(abs(a - 80.0) < 1e-3 for a in angles)


def test_obstacle_splitting_the_yard_is_refused() -> None:
    with pytest.raises(YardError, match="falls into 2 parts"):
        plan_yard(parse_yard(_yard([(0, 0, 200, 100)], nofly=[(95, -5, 105, 105)])))


def test_disjoint_multipolygon_yard_is_refused() -> None:
    with pytest.raises(YardError, match="cannot fly between"):
        plan_yard(parse_yard(_yard([(0, 0, 100, 100), (150, 0, 250, 100)], multi=True)))


def test_readable_altitude_and_spacing_follow_the_camera() -> None:
    plan = plan_yard(parse_yard(_yard([(0, 0, 100, 60)])))
    fw, _ = plan.footprint_m
    assert plan.spacing_m == pytest.approx(0.7 * fw)
    gsd_at_tags = plan.camera.gsd_m_px(plan.altitude_m - 1.5)
    assert 0.2 / 25 / gsd_at_tags == pytest.approx(4.0)  # exactly 4 px per module
    assert plan.altitude_m == plan.readable_altitude_m and not plan.warnings[1:]


def test_bad_options_are_parameter_errors() -> None:
    yard = parse_yard(_yard([(0, 0, 100, 60)]))
    for opts in (PlanOptions(side_overlap=1.0), PlanOptions(speed_m_s=0.0), PlanOptions(altitude_m=1.0),
                 PlanOptions(battery=Battery(0.0, 0.2))):
        with pytest.raises(ParameterError):
            plan_yard(yard, opts)


def test_plan_totals_add_up(small_battery_plan: Plan) -> None:
    p = small_battery_plan
    assert len(p.sorties) > 1
    assert p.length_m == pytest.approx(sum(s.length_m for s in p.sorties))
    assert p.duration_s == pytest.approx(sum(s.duration_s for s in p.sorties))
    assert [s.index for s in p.sorties] == list(range(1, len(p.sorties) + 1))


def test_yard_smaller_than_a_footprint_is_a_yard_error() -> None:
    from planner.geojson_io import load_yard
    from tests.planner.conftest import BAD
    yard = load_yard(BAD / "tiny-yard.geojson")  # loads: the camera decides it is too small
    with pytest.raises(YardError, match="smaller than one camera footprint"):
        plan_yard(yard)
