"""Camera calibration: OpenCV's calibration files in, measured points undistorted into the pinhole,
and every bad file or frame size one line with exit code 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from scanner.calibration_io import camera_from_calibration, read_calibration
from scanner.cli import main
from scanner.errors import BadCalibration
from scanner.pipeline import Pipeline, PipelineConfig
from scanner.twin import build_twin, twin_parameters
from scanner.twin_io import validate_twin
from scanner.undistort import frame_camera, undistort_px
from yardcore.camera import CameraModel

# A 4K camera calibrated off the pinhole: fy ≠ fx, principal point off centre, barrel lens.
K_4K = np.array([[2600.0, 0.0, 1931.5], [0.0, 2590.0, 1071.25], [0.0, 0.0, 1.0]])
D_4K = np.array([[-0.12], [0.03], [0.0004], [-0.0003], [-0.005]])


def write_calibration(path: Path, matrix: object = K_4K, coefficients: object = D_4K, size: tuple | None = (3840, 2160),
                      extra: bool = True) -> Path:
    """A calibration file as OpenCV's calibration sample writes it (`cv2.FileStorage`)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if extra:
        fs.write("calibration_time", "Sat Dec 19 10:00:00 2026")
        fs.write("nframes", 25)
    if size is not None:
        fs.write("image_width", size[0])
        fs.write("image_height", size[1])
    if extra:
        fs.write("board_width", 9)
        fs.write("board_height", 6)
        fs.write("square_size", 0.025)
    if matrix is not None:
        fs.write("camera_matrix", np.asarray(matrix, np.float64))
    if coefficients is not None:
        fs.write("distortion_coefficients", np.asarray(coefficients, np.float64))
    if extra:
        fs.write("avg_reprojection_error", 0.21)
    fs.release()
    return path


@pytest.mark.parametrize("suffix", [".yaml", ".xml"])
def test_reads_opencvs_calibration_file(tmp_path: Path, suffix: str) -> None:
    cam = read_calibration(write_calibration(tmp_path / f"cal{suffix}"))
    assert (cam.image_w_px, cam.image_h_px) == (3840, 2160)
    assert np.allclose(cam.camera_matrix(), K_4K)
    assert np.allclose(cam.distortion, D_4K.ravel()) and len(cam.distortion) == 5
    assert cam.focal_px == 2600.0 and cam.focal_y_px == 2590.0 and cam.principal_point_px == (1931.5, 1071.25)
    assert cam.hfov_deg == pytest.approx(np.degrees(2 * np.arctan(1920 / 2600)))
    assert not cam.is_pinhole


def test_a_pinhole_calibration_is_the_pinhole(tmp_path: Path) -> None:
    f = CameraModel().focal_px
    k = np.array([[f, 0, 1920.0], [0, f, 1080.0], [0, 0, 1]])
    cam = read_calibration(write_calibration(tmp_path / "pin.yaml", k, np.zeros(4), extra=False))
    assert cam.is_pinhole and cam.focal_px == pytest.approx(CameraModel().focal_px)


@pytest.mark.parametrize(("matrix", "coefficients", "size", "message"), [
    (np.eye(2), D_4K, (3840, 2160), "camera_matrix must be 3×3, got 2×2"),
    (np.array([[2600.0, 0, 1920], [0, -1.0, 1080], [0, 0, 1]]), D_4K, (3840, 2160), "focal lengths must be positive"),
    (np.array([[2600.0, 5.0, 1920], [0, 2600, 1080], [0, 0, 1]]), D_4K, (3840, 2160), "no skew"),
    (np.array([[2600.0, 0, 5000], [0, 2600, 1080], [0, 0, 1]]), D_4K, (3840, 2160), "outside the 3840×2160 image"),
    (K_4K, np.zeros((6, 1)), (3840, 2160), "4, 5 or 8"),
    (K_4K, np.zeros((3, 3)), (3840, 2160), "4, 5 or 8"),
    (K_4K, None, (3840, 2160), "no distortion_coefficients"),
    (None, D_4K, (3840, 2160), "no camera_matrix"),
    (K_4K, D_4K, None, "image_width and image_height"),
    (K_4K, np.array([[np.nan], [0], [0], [0]]), (3840, 2160), "non-finite"),
])
def test_bad_calibrations_are_refused_with_the_reason(tmp_path: Path, matrix, coefficients, size, message) -> None:
    path = write_calibration(tmp_path / "bad.yaml", matrix, coefficients, size)
    with pytest.raises(BadCalibration, match=message) as info:
        read_calibration(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(("text", "message"), [
    (None, "no such calibration file"),
    ("camera_matrix: [1, 2\n", "not an OpenCV calibration file"),
    ("not yaml at all {{{", "not an OpenCV calibration file"),
    ("%YAML:1.0\ncamera_matrix: 3\n", "no camera_matrix"),
])
def test_unreadable_files_are_refused(tmp_path: Path, text: str | None, message: str) -> None:
    path = tmp_path / "cal.yaml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(BadCalibration, match=message):
        read_calibration(path)


def test_camera_from_calibration_accepts_4_5_and_8_coefficients() -> None:
    for n in (4, 5, 8):
        cam = camera_from_calibration(K_4K, np.zeros((1, n)), 3840.0, 2160.0)
        assert len(cam.distortion) == n


def test_yard_scan_reports_a_bad_calibration_in_one_line_with_exit_2(tmp_path: Path) -> None:
    bad = write_calibration(tmp_path / "bad.yaml", np.eye(2))
    proc = subprocess.run([sys.executable, "-m", "scanner.cli", "detect", "--camera-calibration", str(bad),
                           str(tmp_path / "frame.png")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"yard-scan: error: {bad}: camera_matrix must be 3×3, got 2×2"]
    assert proc.stdout == ""


def test_yard_scan_run_refuses_a_bad_calibration_before_starting(tmp_path: Path, capsys) -> None:
    rc = main(["run", "--source", str(tmp_path), "--mavlink", "none", "--out", str(tmp_path / "twin.json"),
               "--camera-calibration", str(tmp_path / "missing.yaml")])
    err = capsys.readouterr().err
    assert rc == 2 and err.splitlines() == [f"yard-scan: error: {tmp_path / 'missing.yaml'}: no such calibration file"]
    assert not (tmp_path / "twin.json").exists()


def test_frames_that_are_not_the_calibrated_image_scaled_are_refused(tmp_path: Path, capsys) -> None:
    cal = write_calibration(tmp_path / "cal.yaml")
    frame = tmp_path / "square.png"
    cv2.imwrite(str(frame), np.full((640, 640), 128, np.uint8))
    rc = main(["detect", "--fast", "--camera-calibration", str(cal), str(frame)])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1 and "3840×2160 camera cannot give 640×640 frames" in err[0]


def world_grid() -> np.ndarray:
    """Points on a plane 5 m below the lens covering a 4K frame out to its corners."""
    xs, ys = np.meshgrid(np.linspace(-3.6, 3.6, 13), np.linspace(-2.05, 2.05, 9))
    return np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 5.0)])


def test_undistorted_points_are_the_pinholes() -> None:
    """A point imaged through the calibrated lens (cv2.projectPoints with K and the coefficients)
    and undistorted lands where the ideal pinhole (fx, centre (W/2, H/2)) would have imaged it."""
    cam = camera_from_calibration(K_4K, D_4K, 3840.0, 2160.0)
    pts = world_grid()
    raw, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K_4K, D_4K)
    fixed = undistort_px(raw.reshape(-1, 2), cam)
    pinhole = pts[:, :2] / pts[:, 2:] * cam.focal_px + (1920.0, 1080.0)
    assert np.abs(fixed - pinhole).max() < 1e-3
    assert np.abs(raw.reshape(-1, 2) - pinhole).max() > 100  # the lens moves the corners by > 100 px


def test_a_calibration_scales_to_smaller_frames_of_the_same_shape() -> None:
    cam = camera_from_calibration(K_4K, D_4K, 3840.0, 2160.0)
    half = frame_camera(cam, 1920, 1080)
    assert half.focal_px == 1300.0 and half.principal_point_px == (965.5, 535.375)
    pts = world_grid()
    raw, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K_4K, D_4K)
    raw_half = (raw.reshape(-1, 2) + 0.5) / 2 - 0.5  # the same rays in a 1920×1080 frame's pixels
    fixed_half = undistort_px(raw_half, half)
    assert np.abs(fixed_half - ((undistort_px(raw.reshape(-1, 2), cam) + 0.5) / 2 - 0.5)).max() < 0.26
    assert np.abs(fixed_half - (pts[:, :2] / pts[:, 2:] * 1300.0 + (960.0, 540.0))).max() < 1e-3
    with pytest.raises(BadCalibration, match="scale differently"):
        frame_camera(cam, 1440, 1080)
    assert frame_camera(cam, 1920, 1088).image_h_px == 1088  # a codec's padding is not a crop


def test_the_pipeline_refuses_a_frame_the_calibration_does_not_fit() -> None:
    cam = camera_from_calibration(K_4K, D_4K, 3840.0, 2160.0)
    pipeline = Pipeline(PipelineConfig(tag_size_m=0.2, camera=cam))
    from tests.scanner.synth import TagSpec, background, draw_tag

    img = background(800, 800, seed=3)
    draw_tag(img, TagSpec("SB-1", (400.0, 400.0), 4.0, 0.0))
    with pytest.raises(BadCalibration, match="800×800"):
        pipeline.process_frame(img)
    # The plain pinhole keeps working on frames of any shape, as it always did.
    assert [d.id for d in Pipeline(PipelineConfig(tag_size_m=0.2, camera=CameraModel())).process_frame(img)
            .detections] == ["SB-1"]


def test_the_twin_records_the_calibration_it_was_made_with() -> None:
    from scanner.graph import TrustGraph

    cam = camera_from_calibration(K_4K, D_4K, 3840.0, 2160.0)
    params = twin_parameters(PipelineConfig(tag_size_m=0.2, camera=cam))
    assert params["camera"]["distortion"] == pytest.approx(list(D_4K.ravel()))
    assert params["camera"]["camera_matrix"][0] == [2600.0, 0.0, 1931.5]
    validate_twin(build_twin(TrustGraph(), params=params))
    assert "distortion" not in twin_parameters(PipelineConfig(camera=CameraModel()))["camera"]
