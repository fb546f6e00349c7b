from __future__ import annotations

import cv2
import numpy as np
import pytest

from scanner.decode import DecodeConfig
from scanner.errors import BadParameter
from scanner.model import Direction, Pose
from scanner.pipeline import Pipeline, PipelineConfig, neighbour_pairs
from tests.scanner.synth import grid_scene

PIPE = Pipeline(PipelineConfig(tag_size_m=0.2, decode=DecodeConfig(thorough=True)))


@pytest.fixture(scope="module")
def scene():
    return grid_scene(1920, 1080, 9, 5.0, seed=4)


def _relations(result):
    return {(r.src, r.dst): r.direction for r in result.relations}


def test_heading_0_and_180_give_the_same_north_up_relations(scene) -> None:
    img, _ = scene
    a = PIPE.process_frame(img, Pose(heading_deg=0.0))
    b = PIPE.process_frame(cv2.rotate(img, cv2.ROTATE_180), Pose(heading_deg=180.0))
    assert a.frame == b.frame == "north-up"
    assert len(a.relations) > 10
    assert _relations(a) == _relations(b)
    for ra, rb in zip(sorted(a.relations, key=lambda r: (r.src, r.dst)), sorted(b.relations, key=lambda r: (r.src, r.dst))):
        assert np.allclose(ra.offset_m, rb.offset_m, atol=0.01)


def test_without_heading_the_image_frame_flips(scene) -> None:
    img, _ = scene
    a = PIPE.process_frame(img)
    b = PIPE.process_frame(cv2.rotate(img, cv2.ROTATE_180))
    assert a.frame == "image"
    ra, rb = _relations(a), _relations(b)
    assert ra.keys() == rb.keys()
    assert all(rb[k] is ra[k].opposite for k in ra)
    assert any(d is not Direction.SAME for d in ra.values())


def test_tau_m_is_converted_through_the_tag_scale(scene) -> None:
    img, _ = scene
    r = Pipeline(PipelineConfig(tag_size_m=0.2, tau_m=0.05)).process_frame(img)
    assert r.scale_m_px == pytest.approx(0.2 / 105, rel=0.01)
    assert r.tau_px == pytest.approx(0.05 / r.scale_m_px)
    huge = Pipeline(PipelineConfig(tag_size_m=0.2, tau_m=100.0)).process_frame(img)
    assert {x.direction for x in huge.relations} == {Direction.SAME}


@pytest.mark.parametrize("kwargs,match", [({"tau_px": 0}, "tau_px"), ({"tau_m": 0.1}, "needs tag_size_m"),
                                          ({"tag_size_m": -1}, "tag_size_m"), ({"neighbours_k": -1}, "neighbours_k"),
                                          ({"id_pattern": "("}, "regular expression")])
def test_bad_config(kwargs, match) -> None:
    with pytest.raises(BadParameter, match=match):
        PipelineConfig(**kwargs)


def test_neighbour_pairs() -> None:
    pts = np.array([[0, 0], [1, 0], [2, 0], [10, 0]], float)
    assert neighbour_pairs(pts, 0) == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    assert neighbour_pairs(pts, 1) == [(0, 1), (1, 2), (2, 3)]
    assert neighbour_pairs(pts[:1], 3) == []


def test_provenance_and_hint(scene) -> None:
    img, _ = scene
    p = Pipeline(PipelineConfig())
    r = p.process_frame(img, Pose(heading_deg=10.0, sortie=2, waypoint=7), frame_index=42, t_s=1.5)
    assert (r.provenance.frame_index, r.provenance.t_s, r.provenance.sortie, r.provenance.waypoint) == (42, 1.5, 2, 7)
    assert r.scale_m_px is None and all(x.offset_m is None for x in r.relations)
    assert p.module_px_hint == pytest.approx(5.0, rel=0.02)
    assert r.ms > 0


def test_ring_radius_sets_the_apparent_side() -> None:
    from scanner.model import Detection, Ring, Tag
    from scanner.pipeline import apparent_sides

    def det(side, ring):
        return Detection(Tag("A", ((0, 0),) * 4, (0.0, 0.0), side, side / 21), ring, (0.0, 0.0))

    dets = [det(100.0, Ring((0, 0), 95.0)), det(100.0, None), det(100.0, Ring((0, 0), 120.0))]
    # ratio 0.9: 95/0.9 = 105.6 is 5.6 % off the measured side, so it is not trusted
    assert apparent_sides(dets, 0.9).tolist() == [100.0, 100.0, 100.0]
    assert apparent_sides(dets, 0.93).tolist() == pytest.approx([95.0 / 0.93, 100.0, 100.0])
    assert apparent_sides(dets, None).tolist() == [100.0, 100.0, 100.0]


def test_a_ring_beside_its_tag_sets_no_apparent_side() -> None:
    """Only rings printed around tags share one radius/side ratio; a marker beside a tag has a
    size of its own, so even a radius that would fit the ratio leaves the measured side."""
    from scanner.model import Detection, Ring, Tag
    from scanner.pipeline import apparent_sides

    tag = Tag("A", ((0, 0),) * 4, (0.0, 0.0), 100.0, 100.0 / 21)
    around = Detection(tag, Ring((2.0, -1.0), 95.0), (2.0, -1.0))
    beside = Detection(tag, Ring((160.0, 0.0), 95.0), (160.0, 0.0))
    assert apparent_sides([around, beside], 0.93).tolist() == pytest.approx([95.0 / 0.93, 100.0])


def test_ring_ratio_is_estimated_from_the_frames(scene) -> None:
    img, drawn = scene
    p = Pipeline(PipelineConfig(tag_size_m=0.2))
    p.process_frame(img)
    # synth rings: radius 1.05 sides; sub-pixel sides read ~0.6 % short
    assert p.ring_per_side == pytest.approx(1.05 / 0.994, abs=0.01)
