"""Camera calibration files: OpenCV's own format in, a checked `CameraModel` out.

The file is what OpenCV's calibration sample (`samples/cpp/calibration.cpp`, and the
`camera_calibration` tutorial) writes with `cv2.FileStorage`, as YAML or XML:

    %YAML:1.0
    image_width: 3840
    image_height: 2160
    camera_matrix: !!opencv-matrix
       rows: 3
       cols: 3
       dt: d
       data: [ 2560., 0., 1920., 0., 2560., 1080., 0., 0., 1. ]
    distortion_coefficients: !!opencv-matrix
       rows: 5
       cols: 1
       dt: d
       data: [ -0.1, 0.02, 0., 0., 0. ]

Other members (calibration_time, board size, reprojection error, …) are ignored. The image
size is required: it says which frames the matrix belongs to (frames of another size must be
the same image scaled, which the pipeline checks per frame size). Reading is the only I/O;
`camera_from_calibration` checks the values and is pure.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import cv2
import numpy as np

from scanner.errors import BadCalibration
from yardcore.camera import CameraModel

COEFFICIENT_COUNTS = (4, 5, 8)  # k1 k2 p1 p2; + k3; + k4 k5 k6


def camera_from_calibration(matrix: object, coefficients: object, width_px: object, height_px: object,
                            source: str = "calibration") -> CameraModel:
    """A `CameraModel` from a calibration's camera matrix, distortion coefficients and image size.

    Checks: a 3×3 matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with positive finite focal
    lengths, no skew and the principal point inside the image; 4, 5 or 8 finite coefficients;
    a positive image size. Raises BadCalibration naming `source` and what is wrong.
    """
    def bad(what: str) -> BadCalibration:
        return BadCalibration(f"{source}: {what}")

    k = _array(matrix)
    if k is None or k.shape != (3, 3):
        raise bad(f"camera_matrix must be 3×3, got {'nothing' if k is None else '×'.join(map(str, k.shape))}")
    if not np.isfinite(k).all():
        raise bad("camera_matrix holds a non-finite value")
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    if not (fx > 0 and fy > 0):
        raise bad(f"camera_matrix focal lengths must be positive, got fx = {fx:g}, fy = {fy:g}")
    if abs(k[0, 1]) > 1e-9 * fx or k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        raise bad("camera_matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
    d = _array(coefficients)
    if d is None:
        raise bad("no distortion_coefficients")
    if d.ndim > 2 or (d.ndim == 2 and min(d.shape) != 1) or d.size not in COEFFICIENT_COUNTS:
        shape = "×".join(map(str, d.shape))
        raise bad(f"distortion_coefficients must be a vector of 4, 5 or 8 (k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {shape}")
    if not np.isfinite(d).all():
        raise bad("distortion_coefficients hold a non-finite value")
    w, h = _size(width_px), _size(height_px)
    if w is None or h is None:
        raise bad("image_width and image_height must be positive integers (the size of the calibrated images)")
    if not (0 <= cx <= w and 0 <= cy <= h):
        raise bad(f"principal point ({cx:g}, {cy:g}) lies outside the {w}×{h} image")
    hfov = math.degrees(2 * math.atan(w / (2 * fx)))
    try:
        return CameraModel(hfov_deg=hfov, image_w_px=w, image_h_px=h, fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy,
                           distortion=tuple(float(v) for v in d.ravel()))
    except ValueError as exc:
        raise bad(str(exc)) from None


def _array(value: object) -> np.ndarray | None:
    if not isinstance(value, np.ndarray) or value.size == 0:
        return None
    return value.astype(np.float64)


def _size(value: object) -> int | None:
    if isinstance(value, float) and value.is_integer() and value > 0:
        return int(value)
    return None


def read_calibration(path: str | os.PathLike[str]) -> CameraModel:
    """The camera described by the OpenCV calibration file at `path` (YAML or XML, as
    `cv2.FileStorage` writes it); BadCalibration for a missing, unreadable or invalid file."""
    p = Path(path)
    if not p.is_file():
        raise BadCalibration(f"{p}: no such calibration file")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # a parse error surfaces as a SystemError wrapping cv2.error
        cause = exc.__cause__ or exc.__context__ or exc
        raise BadCalibration(f"{p}: not an OpenCV calibration file ({_first_line(cause)})") from None
    try:
        if not fs.isOpened():
            raise BadCalibration(f"{p}: not an OpenCV calibration file (cv2.FileStorage cannot open it)")
        matrix_node = fs.getNode("camera_matrix")
        if matrix_node.empty() or not matrix_node.isMap():
            raise BadCalibration(f"{p}: no camera_matrix (an !!opencv-matrix as OpenCV's calibration writes)")
        dist_node = fs.getNode("distortion_coefficients")
        if dist_node.empty() or not dist_node.isMap():
            raise BadCalibration(f"{p}: no distortion_coefficients (an !!opencv-matrix)")
        try:
            matrix, coefficients = matrix_node.mat(), dist_node.mat()
        except cv2.error as exc:
            raise BadCalibration(f"{p}: a matrix cannot be read ({_first_line(exc)})") from None
        width, height = _real(fs.getNode("image_width")), _real(fs.getNode("image_height"))
    finally:
        fs.release()
    return camera_from_calibration(matrix, coefficients, width, height, source=str(p))


def _real(node: cv2.FileNode) -> float | None:
    return float(node.real()) if not node.empty() and (node.isReal() or node.isInt()) else None


def _first_line(exc: BaseException) -> str:
    """OpenCV's parser message shortened to "line N: what" (it names the file, which we already do)."""
    text = " ".join(ln.strip() for ln in str(exc).splitlines() if ln.strip())
    m = re.search(r"in function '[^']*?\((\d+)\): (.*)'", text)
    if m:
        return f"line {m.group(1)}: {m.group(2)}"
    _, _, tail = text.rpartition("error: ")
    return tail or type(exc).__name__
