from __future__ import annotations

import cv2
import numpy as np
import pytest

from scanner.errors import BadImage, SourceError
from scanner.frames_io import FrameSource, read_image, read_pose_csv


def test_pose_csv_nearest_in_time(tmp_path) -> None:
    p = tmp_path / "poses.csv"
    p.write_text("time,lat,lon,alt,heading,sortie,waypoint,roll,pitch\n"
                 "0.0,47.0,8.0,10,90,1,3,0.5,-0.5\n1.0,47.1,8.1,11,270,1,4,,\n")
    track = read_pose_csv(p, max_gap_s=0.6)
    a = track.at(0.4)
    assert (a.lat, a.heading_deg, a.sortie, a.waypoint, a.roll_deg) == (47.0, 90.0, 1, 3, 0.5)
    b = track.at(0.6)
    assert b.waypoint == 4 and b.roll_deg is None
    assert track.at(2.0) is None and track.at(None) is None


@pytest.mark.parametrize("text,match", [
    ("lat,lon\n47,8\n", "time column"),
    ("time,lat,lon\n0,95,8\n", "out of range"),
    ("time,lat,lon\n,47,8\n", "missing time"),
    ("time,lat,lon\n0,47,nan\n", "not finite"),
    ("", "empty pose CSV"),
])
def test_pose_csv_errors(tmp_path, text, match) -> None:
    p = tmp_path / "p.csv"
    p.write_text(text)
    with pytest.raises(SourceError, match=match):
        read_pose_csv(p)


def test_pose_csv_missing_file(tmp_path) -> None:
    with pytest.raises(SourceError, match="cannot read pose CSV"):
        read_pose_csv(tmp_path / "nope.csv")


def test_folder_source_orders_and_reports_bad_frames(tmp_path) -> None:
    img = np.full((40, 60), 128, np.uint8)
    cv2.imwrite(str(tmp_path / "b.png"), img)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    (tmp_path / "c.jpg").write_bytes(b"not a jpeg")
    (tmp_path / "notes.txt").write_text("ignored")
    frames = list(FrameSource(tmp_path, fps=10.0))
    assert [f.name for f in frames] == ["a.png", "b.png", "c.jpg"]
    assert [f.t_s for f in frames] == [0.0, 0.1, 0.2]
    assert frames[2].image is None and "not a decodable image" in frames[2].error


def test_sources_that_are_not_there(tmp_path) -> None:
    with pytest.raises(SourceError, match="no images"):
        FrameSource(tmp_path)
    with pytest.raises(SourceError, match="no such file"):
        FrameSource(tmp_path / "missing")
    (tmp_path / "x.mp4").write_bytes(b"garbage")
    with pytest.raises(SourceError, match="not a readable video"):
        FrameSource(tmp_path / "x.mp4")
    with pytest.raises(BadImage, match="empty file"):
        (tmp_path / "e.png").write_bytes(b"")
        read_image(tmp_path / "e.png")
