"""Ring markers beside their tags (the paper's Algorithm 2): search, metric radius, one-to-one association."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from scanner import rings as rings_module
from scanner.errors import BadParameter
from scanner.model import Pose, Ring, Tag
from scanner.pipeline import Pipeline, PipelineConfig
from scanner.rings import RingConfig, associate, hole_circles
from tests.scanner.synth import TagSpec, background, draw_tag, grid_scene
from yardcore.camera import CameraModel

MODULE_PX = 4.0
SIDE_PX = 21 * MODULE_PX  # a version-1 symbol: short payloads
TAG_M = 0.20
PX_M = SIDE_PX / TAG_M  # the frame's scale at the tags: 420 px per metre


def draw_marker(img: np.ndarray, centre_px: tuple[float, float], radius_m: float = 0.10,
                width_m: float = 0.02) -> None:
    """A black ring on its own white disc label (1.5 cm of white beyond the stroke), as stuck
    beside a tag; lengths in metres at the tags' scale, the centre exact to 1/16 px."""
    s = 16
    c = (round(centre_px[0] * s), round(centre_px[1] * s))
    cv2.circle(img, c, round((radius_m + width_m / 2 + 0.015) * PX_M * s), 255, -1, cv2.LINE_AA, 4)
    cv2.circle(img, c, round(radius_m * PX_M * s), 0, max(1, round(width_m * PX_M)), cv2.LINE_AA, 4)


def beside(centre_px: tuple[float, float], sides: float, bearing_deg: float) -> tuple[float, float]:
    """The point `sides` tag sides from `centre_px` towards `bearing_deg` (image axes: 0° right, 90° down)."""
    a = math.radians(bearing_deg)
    return centre_px[0] + sides * SIDE_PX * math.cos(a), centre_px[1] + sides * SIDE_PX * math.sin(a)


def scan(img: np.ndarray, tag_size_m: float | None = TAG_M, detector: str = "contours") -> tuple[Pipeline, dict]:
    pipe = Pipeline(PipelineConfig(tag_size_m=tag_size_m, rings=RingConfig(detector=detector)))
    return pipe, {d.id: d for d in pipe.process_frame(img).detections}


# Every search result below must hold whichever detector proposes the candidate circles.
DETECTORS = pytest.mark.parametrize("detector", ["contours", "hough", "both"])


# (distance in tag sides, bearing in degrees, associated?): the threshold is 3 sides; rings
# further out but within the 4-side search radius are verified and still not used.
DISTANCES = [
    (1.7, 0.0, True),
    (1.7, 135.0, True),
    (2.2, 60.0, True),
    (2.9, 200.0, True),
    (3.3, 30.0, False),
    (3.8, 250.0, False),
    (5.0, 90.0, False),
    (2.5, 315.0, True),
]


@DETECTORS
def test_a_ring_beside_its_tag_is_associated_within_the_threshold_and_not_beyond(detector: str) -> None:
    img = background(3840, 2160, seed=7)
    cells = []
    for i, (sides, bearing, _) in enumerate(DISTANCES):
        tag_c = (480.0 + 960.0 * (i % 4) + 0.3 * i, 540.0 + 1080.0 * (i // 4) + 0.17 * i)
        ring_c = beside(tag_c, sides, bearing)
        draw_marker(img, ring_c)
        drawn = draw_tag(img, TagSpec(f"B-{i}", tag_c, MODULE_PX, 23.0 * i))
        assert drawn.side_px == SIDE_PX
        cells.append((tag_c, ring_c))
    pipe, found = scan(img, detector=detector)
    assert sorted(found) == sorted(f"B-{i}" for i in range(len(DISTANCES)))
    for i, ((sides, bearing, associated), (tag_c, ring_c)) in enumerate(zip(DISTANCES, cells)):
        d = found[f"B-{i}"]
        if associated:
            assert d.ring is not None, (sides, bearing)
            assert d.position_px == d.ring.center_px
            assert math.dist(d.position_px, ring_c) < 0.5, (sides, bearing, d.position_px, ring_c)
            assert abs(d.ring.radius_px - 0.10 * PX_M) < 1.0
        else:
            assert d.ring is None, (sides, bearing, d.ring)
            assert math.dist(d.position_px, tag_c) < 1.0
    # A marker's size says nothing of the tag's: rings beside tags set no ring/side ratio.
    assert pipe.ring_per_side is None
    # Without the tag size there is no metric scale for the paper's 7–15 cm: no marker is used.
    _, unscaled = scan(img, None, detector)
    assert all(d.ring is None for d in unscaled.values())


@DETECTORS
def test_two_tags_and_two_rings_pair_one_to_one_nearest_first(detector: str) -> None:
    """B is nearer A's ring (1.85 sides) than its own (2.1 sides), but A is nearer still
    (1.75 sides): A takes that ring, and B falls back to its own."""
    img = background(1920, 1080, seed=3)
    a = (600.0, 400.0)
    b = (a[0] + 3.6 * SIDE_PX, a[1])
    r1, r2 = beside(a, 1.75, 0.0), beside(b, 2.1, 90.0)
    for r in (r1, r2):
        draw_marker(img, r)
    draw_tag(img, TagSpec("A-1", a, MODULE_PX, 0.0))
    draw_tag(img, TagSpec("B-2", b, MODULE_PX, 0.0))
    _, found = scan(img, detector=detector)
    assert math.dist(found["A-1"].position_px, r1) < 0.5
    assert math.dist(found["B-2"].position_px, r2) < 0.5


# (radius in metres, used?): the paper's 7–15 cm only (with 3 % for the scale's own error).
RADII = [(0.05, False), (0.064, False), (0.075, True), (0.10, True), (0.125, True), (0.145, True), (0.162, False),
         (0.19, False)]


@DETECTORS
def test_only_rings_of_the_papers_metric_radius_are_used(detector: str) -> None:
    img = background(3840, 2160, seed=11)
    cells = []
    for i, (radius_m, _) in enumerate(RADII):
        tag_c = (480.0 + 960.0 * (i % 4), 540.0 + 1080.0 * (i // 4))
        ring_c = beside(tag_c, 2.3, 90.0 * i + 45.0)
        draw_marker(img, ring_c, radius_m)
        draw_tag(img, TagSpec(f"R-{i}", tag_c, MODULE_PX, 10.0 * i))
        cells.append((tag_c, ring_c))
    _, found = scan(img, detector=detector)
    for i, ((radius_m, used), (tag_c, ring_c)) in enumerate(zip(RADII, cells)):
        d = found[f"R-{i}"]
        if used:
            assert d.ring is not None and math.dist(d.position_px, ring_c) < 0.5, radius_m
            assert abs(d.ring.radius_px - radius_m * PX_M) < 1.0
        else:
            assert d.ring is None, (radius_m, d.ring)
            assert math.dist(d.position_px, tag_c) < 1.0


@DETECTORS
def test_rings_around_and_beside_tags_in_one_frame(detector: str) -> None:
    """A ring printed around its tag (1.05 sides, outside 7–15 cm for this tag) is still
    found by the tag-relative search; the product's position is always the ring's centre."""
    img = background(1920, 1080, seed=5)
    around = draw_tag(img, TagSpec("C-1", (420.3, 520.6), MODULE_PX, 33.0, ring=True))
    ring_c = beside((1000.0, 520.0), 1.9, 160.0)
    draw_marker(img, ring_c)
    draw_tag(img, TagSpec("C-2", (1000.0, 520.0), MODULE_PX, 71.0))
    draw_tag(img, TagSpec("C-3", (1550.0, 520.0), MODULE_PX, 12.0))
    _, found = scan(img, detector=detector)
    c1, c2, c3 = found["C-1"], found["C-2"], found["C-3"]
    assert c1.ring is not None and math.dist(c1.position_px, around.center_px) < 1.0
    assert around.ring_radius_px is not None and abs(c1.ring.radius_px - around.ring_radius_px) < 1.0
    assert c2.ring is not None and math.dist(c2.position_px, ring_c) < 0.5
    assert c3.ring is None and c3.position_px == c3.tag.center_px


def _turned(centre: tuple[float, float], point: tuple[float, float], angle_deg: float,
            to: tuple[float, float]) -> tuple[float, float]:
    """Where `point` goes when `centre` moves to `to` and turns by `angle_deg` (image axes, as `draw_tag`)."""
    a = math.radians(angle_deg)
    dx, dy = point[0] - centre[0], point[1] - centre[1]
    return to[0] + dx * math.cos(a) - dy * math.sin(a), to[1] + dx * math.sin(a) + dy * math.cos(a)


def test_a_ring_not_seen_again_is_where_it_lay_beside_its_tag() -> None:
    """Algorithm 2's placeholder: once a product's ring beside its tag has been seen, a frame
    that sees the tag (moved, turned) but not the ring puts the product where the ring lies."""
    tag1, turn = (900.0, 500.0), 35.0
    ring1 = beside(tag1, 1.8, 40.0)
    again = background(1920, 1080, seed=22)  # the marker covered, or out of view
    tag2 = (1200.0, 600.0)
    draw_tag(again, TagSpec("M-1", tag2, MODULE_PX, 20.0 + turn))
    pipe = Pipeline(PipelineConfig(tag_size_m=TAG_M))
    for k, shift in enumerate((0.0, 40.0)):  # seen twice with its ring: once could be a false circle
        first = background(1920, 1080, seed=21 + 10 * k)
        draw_marker(first, (ring1[0] + shift, ring1[1]))
        draw_tag(first, TagSpec("M-1", (tag1[0] + shift, tag1[1]), MODULE_PX, 20.0))
        seen = pipe.process_frame(first).detections[0]
        assert seen.ring is not None and math.dist(seen.position_px, (ring1[0] + shift, ring1[1])) < 0.5
        if k == 0:  # one sighting of a ring does not stand for it yet
            once = pipe.process_frame(again).detections[0]
            assert once.position_px == once.tag.center_px
    d = pipe.process_frame(again).detections[0]
    assert d.ring is None
    assert math.dist(d.position_px, _turned(tag1, ring1, turn, tag2)) < 2.0, d.position_px
    # A product never seen with its ring stays at its tag's centre.
    fresh = Pipeline(PipelineConfig(tag_size_m=TAG_M)).process_frame(again).detections[0]
    assert fresh.position_px == fresh.tag.center_px


def test_a_tag_whose_ring_may_be_out_of_view_gives_no_relation_and_no_fix() -> None:
    """In a yard with rings beside the tags (seen twice), a tag near the image edge with no ring
    seen (yet) may have its ring just outside: its position is unknown, so it relates to nothing and
    has no geodetic fix, though it counts as seen. Further in, no ring means none."""
    def frame(edge_x: float) -> np.ndarray:
        img = background(1920, 1080, seed=31)
        for name, c, bearing in (("F-1", (800.0, 300.0), 20.0), ("G-2", (1300.0, 750.0), 250.0)):
            draw_marker(img, beside(c, 1.8, bearing))
            draw_tag(img, TagSpec(name, c, MODULE_PX, 15.0))
        draw_tag(img, TagSpec("E-3", (edge_x, 560.0), MODULE_PX, 50.0))
        return img

    pose = Pose(lat=51.43, lon=6.76, alt_m=6.0, heading_deg=0.0)
    cfg = PipelineConfig(tag_size_m=TAG_M, camera=CameraModel(image_w_px=1920, image_h_px=1080))
    for edge_x, placed in ((110.0, False), (960.0, True)):
        pipe, img = Pipeline(cfg), frame(edge_x)
        pipe.process_frame(img, pose)  # F and G show the yard's rings beside their tags
        r = pipe.process_frame(img, pose)
        assert sorted(d.id for d in r.detections) == ["E-3", "F-1", "G-2"]
        assert all(d.ring is not None for d in r.detections if d.id != "E-3")
        related = {x.src for x in r.relations} | {x.dst for x in r.relations}
        assert ("E-3" in related) == placed, edge_x
        assert ("E-3" in {g.id for g in r.geo}) == placed, edge_x
        assert {"F-1", "G-2"} <= related and {"F-1", "G-2"} <= {g.id for g in r.geo}


def test_a_product_shown_without_a_ring_in_full_view_is_taken_to_have_none() -> None:
    """Three sightings with the whole search area in view and no ring: the search beside the
    tag (the costliest part of a frame's ring search) is not run for it again, and near the
    image edge its tag's centre is its position."""
    pose = Pose(lat=51.43, lon=6.76, alt_m=6.0, heading_deg=0.0)
    pipe = Pipeline(PipelineConfig(tag_size_m=TAG_M, camera=CameraModel(image_w_px=1920, image_h_px=1080)))

    def frame(n_x: float, ring: bool = False) -> np.ndarray:
        img = background(1920, 1080, seed=41)
        for name, c in (("F-1", (800.0, 300.0)), ("G-2", (1300.0, 750.0))):  # the yard's rings beside tags
            draw_marker(img, beside(c, 1.8, 30.0))
            draw_tag(img, TagSpec(name, c, MODULE_PX, 15.0))
        if ring:
            draw_marker(img, beside((n_x, 560.0), 1.8, 200.0))
        draw_tag(img, TagSpec("N-3", (n_x, 560.0), MODULE_PX, 50.0))
        return img

    for _ in range(3):
        n = {d.id: d for d in pipe.process_frame(frame(960.0), pose).detections}["N-3"]
        assert n.ring is None
    assert pipe.ringless["N-3"] == 3
    late = {d.id: d for d in pipe.process_frame(frame(960.0, ring=True), pose).detections}["N-3"]
    assert late.ring is None and late.position_px == late.tag.center_px  # not looked for any more
    edge = pipe.process_frame(frame(110.0), pose)
    assert "N-3" in {x.src for x in edge.relations} and "N-3" in {g.id for g in edge.geo}


def _tag(x: float, y: float, side: float = 100.0, name: str = "T") -> Tag:
    h = side / 2
    return Tag(name, ((x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h)), (x, y), side, side / 21)


def _ring(x: float, y: float, r: float = 50.0) -> Ring:
    return Ring((x, y), r)


# Tags of side 100 px, threshold 3 sides: (tag centres, each tag's candidate rings, expected ring centres).
ASSOCIATIONS = [
    pytest.param([(0, 0)], [[_ring(150, 0)]], [(150, 0)], id="within"),
    pytest.param([(0, 0)], [[_ring(300, 0)]], [(300, 0)], id="on the threshold"),
    pytest.param([(0, 0)], [[_ring(301, 0)]], [None], id="beyond"),
    pytest.param([(0, 0)], [[_ring(250, 0), _ring(0, -160)]], [(0, -160)], id="the nearest of two"),
    pytest.param([(0, 0), (340, 0)], [[_ring(160, 0)], [_ring(160, 0)]], [(160, 0), None],
                 id="one ring, two tags: the nearer tag"),
    pytest.param([(0, 0), (340, 0)], [[_ring(150, 0), _ring(340, 220)], [_ring(150, 0), _ring(340, 220)]],
                 [(150, 0), (340, 220)], id="two tags, two rings: nearest pair first"),
    pytest.param([(0, 0), (340, 0)], [[_ring(160, 0)], [_ring(160.2, 0.1)]], [(160, 0), None],
                 id="one ring refined from both tags"),
    pytest.param([(0, 0)], [[_ring(0.4, 0.2, 90), _ring(150, 0)]], [(0.4, 0.2)], id="a ring around beats one beside"),
    pytest.param([(0, 0)], [[]], [None], id="no ring"),
]


@pytest.mark.parametrize("centres, rings, expected", ASSOCIATIONS)
def test_algorithm_2_one_ring_per_tag_one_tag_per_ring(centres, rings, expected) -> None:
    tags = [_tag(x, y, name=f"T{i}") for i, (x, y) in enumerate(centres)]
    got = associate(tags, rings, RingConfig().threshold_sides)
    assert [None if r is None else r.center_px for r in got] == [None if e is None else tuple(map(float, e))
                                                                 for e in expected]


def test_ring_config_refuses_an_empty_radius_range_or_a_threshold_beyond_the_search() -> None:
    with pytest.raises(BadParameter, match="radius"):
        RingConfig(min_radius_m=0.15, max_radius_m=0.07)
    with pytest.raises(BadParameter, match="threshold"):
        RingConfig(threshold_sides=5.0, search_sides=4.0)


def test_ring_config_refuses_an_unknown_detector() -> None:
    with pytest.raises(BadParameter, match="detector"):
        RingConfig(detector="ransac")


def _canvas() -> np.ndarray:
    return background(400, 400, seed=2)


def _ring_img(img: np.ndarray) -> None:
    cv2.circle(img, (200 * 16, 200 * 16), 60 * 16, 255, -1, cv2.LINE_AA, 4)
    cv2.circle(img, (200 * 16 + 5, 200 * 16 + 3), 45 * 16, 0, 8, cv2.LINE_AA, 4)


def _disc_img(img: np.ndarray) -> None:
    cv2.circle(img, (200 * 16, 200 * 16), 45 * 16, 0, -1, cv2.LINE_AA, 4)


def _broken_img(img: np.ndarray) -> None:
    cv2.circle(img, (200 * 16, 200 * 16), 60 * 16, 255, -1, cv2.LINE_AA, 4)
    cv2.ellipse(img, (200, 200), (45, 45), 0, 20, 340, 0, 8, cv2.LINE_AA)


def _small_img(img: np.ndarray) -> None:
    cv2.circle(img, (200 * 16, 200 * 16), 12 * 16, 0, 4, cv2.LINE_AA, 4)


# (what is drawn, candidate expected at (200.3, 200.2) px?): a candidate is a round light hole
# in a dark closed stroke of the radius asked for (here 35–55 px); filled, open or too small is none.
HOLES = [
    pytest.param(_ring_img, True, id="ring"),
    pytest.param(_disc_img, False, id="filled disc"),
    pytest.param(_broken_img, False, id="ring with a gap"),
    pytest.param(_small_img, False, id="ring too small"),
]


@pytest.mark.parametrize("draw, found", HOLES)
def test_hole_circles_finds_the_inside_of_a_closed_ring_only(draw, found) -> None:
    img = _canvas()
    draw(img)
    circles = hole_circles(img, 35.0, 55.0, RingConfig().hole_contrast)
    near = [c for c in circles if math.dist(c[:2], (200.3, 200.2)) < 3.0]
    assert bool(near) == found, circles
    if found:
        assert 35.0 <= near[0][2] <= 45.0  # the hole's radius: inside the stroke


def test_the_contour_search_runs_once_per_frame_whatever_the_number_of_tags(monkeypatch) -> None:
    """The costly part of the frame-level search (the hole map) is one pass for all tags; the
    per-tag Hough search is not run at all with the "contours" detector."""
    img = background(3840, 2160, seed=9)
    rings = []
    for i in range(8):
        tag_c = (480.0 + 960.0 * (i % 4), 540.0 + 1080.0 * (i // 4))
        rings.append(beside(tag_c, 1.9, 45.0 * i))
        draw_marker(img, rings[-1])
        draw_tag(img, TagSpec(f"K-{i}", tag_c, MODULE_PX, 11.0 * i))
    calls = {"holes": 0, "hough": 0}
    real = rings_module.hole_circles

    def counted(*args, **kwargs):
        calls["holes"] += 1
        return real(*args, **kwargs)

    def no_hough(*args, **kwargs):
        calls["hough"] += 1
        return np.zeros((0, 3), np.float32)

    monkeypatch.setattr(rings_module, "hole_circles", counted)
    monkeypatch.setattr(rings_module, "hough_circles", no_hough)
    _, found = scan(img)
    assert calls == {"holes": 1, "hough": 0}
    for i, ring_c in enumerate(rings):
        assert math.dist(found[f"K-{i}"].position_px, ring_c) < 0.5


@DETECTORS
def test_rings_printed_around_their_tags_need_no_search_for_candidates(detector: str, monkeypatch) -> None:
    """A ring around its tag is verified from the tag's own centre: a frame whose tags all
    carry one runs neither the hole map nor a Hough transform."""
    img, drawn = grid_scene(1920, 1080, 12, 4.0, seed=7, ring_share=1.0)
    calls = {"hole_circles": 0, "hough_circles": 0}

    def counting(name: str):
        real = getattr(rings_module, name)

        def counted(*args, **kwargs):
            calls[name] += 1
            return real(*args, **kwargs)
        return counted

    for name in calls:
        monkeypatch.setattr(rings_module, name, counting(name))
    _, found = scan(img, detector=detector)
    assert len(found) == len(drawn) and calls == {"hole_circles": 0, "hough_circles": 0}
    for d in drawn:
        ring = found[d.payload].ring
        assert ring is not None and math.dist(ring.center_px, d.center_px) < 0.5
        assert abs(ring.radius_px - d.ring_radius_px) < 1.0


def test_no_ring_is_found_on_the_background_between_tags() -> None:
    """Frames of tags with and without rings around them, in sequence as the daemon sees
    them: a tag without a ring gets none (the verification once took a featureless patch
    between three tags, a few of whose rays crossed the neighbours' strokes, for a ring)."""
    pipe = Pipeline(PipelineConfig(tag_size_m=TAG_M))
    for i in range(4):
        img, drawn = grid_scene(1920, 1080, 20, 4.0, seed=100 + i)
        truth = {d.payload: d for d in drawn}
        for det in pipe.process_frame(img, Pose(heading_deg=0.0), i, i / 30.0).detections:
            assert (det.ring is not None) == (truth[det.id].ring_radius_px is not None), (i, det.id, det.ring)
            assert math.dist(det.position_px, truth[det.id].center_px) < 1.0, (i, det.id)


def _marker_at_centre(img: np.ndarray) -> None:
    draw_marker(img, (200.0, 200.0), radius_m=52.0 / PX_M)


def _marker_behind_a_strap(img: np.ndarray) -> None:
    _marker_at_centre(img)
    img[185:215, :] = 90  # a dark strap across the marker: the stroke still shows on most rays


# (what is drawn, a ring of radius ~52 px verified about (200, 200)?): the verification asks
# for a dark stroke on most rays, not a dip in the mean that a few black rays can make.
VERIFIED = [
    pytest.param(_marker_at_centre, True, id="marker"),
    pytest.param(_marker_behind_a_strap, True, id="marker behind a strap"),
    pytest.param(lambda img: None, False, id="featureless patch"),
]


@pytest.mark.parametrize("draw, verified", VERIFIED)
def test_refine_ring_verifies_a_stroke_seen_on_most_rays_only(draw, verified) -> None:
    img = _canvas()
    draw(img)
    ring = rings_module.refine_ring(img, (201.5, 199.0), 28.0, 65.0, 10.0)
    assert (ring is not None) == verified, ring
    if verified:
        assert math.dist(ring.center_px, (200.0, 200.0)) < 0.3 and abs(ring.radius_px - 52.0) < 0.5
