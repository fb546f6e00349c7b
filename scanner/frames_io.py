"""Frame sources at the edge: images from files, a folder of images or a video, and pose CSVs."""

from __future__ import annotations

import bisect
import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from scanner.errors import BadImage, SourceError
from scanner.model import Pose

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}


def read_image(path: str | os.PathLike[str], gray: bool = True) -> np.ndarray:
    """Decode an image file; `BadImage` naming the file if it cannot be read or decoded."""
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError as exc:
        raise BadImage(f"{path}: cannot read file: {exc.strerror or exc}") from None
    if data.size == 0:
        raise BadImage(f"{path}: empty file")
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    if img is None:
        raise BadImage(f"{path}: not a decodable image (corrupt or unsupported format)")
    return img


@dataclass(frozen=True)
class SourceFrame:
    """One frame from a source; `image` is None (and `error` set) when it could not be decoded."""

    index: int
    t_s: float | None
    name: str
    image: np.ndarray | None
    error: str | None = None


class FrameSource:
    """A folder of images (sorted by name) or a video file, read one frame at a time."""

    def __init__(self, source: str | os.PathLike[str], fps: float | None = None) -> None:
        self.path = Path(source)
        self.fps = fps
        if self.path.is_dir():
            self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self.files:
                raise SourceError(f"{source}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
            self.kind = "frames"
            self.total: int | None = len(self.files)
        elif self.path.is_file():
            self.files = []
            cap = cv2.VideoCapture(str(self.path))
            try:
                if not cap.isOpened():
                    raise SourceError(f"{source}: not a readable video file")
                count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
                video_fps = cap.get(cv2.CAP_PROP_FPS)
            finally:
                cap.release()
            self.kind = "video"
            self.total = count if count > 0 else None
            if self.fps is None and video_fps and video_fps > 0 and math.isfinite(video_fps):
                self.fps = float(video_fps)
        else:
            raise SourceError(f"{source}: no such file or folder")

    def __iter__(self) -> Iterator[SourceFrame]:
        if self.kind == "frames":
            for i, path in enumerate(self.files):
                t = i / self.fps if self.fps else None
                try:
                    yield SourceFrame(i, t, path.name, read_image(path))
                except BadImage as exc:
                    yield SourceFrame(i, t, path.name, None, str(exc))
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            i = 0
            while True:
                ok, frame = cap.read()
                if not ok or frame is None:
                    break
                t = i / self.fps if self.fps else cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                yield SourceFrame(i, t, f"{self.path.name}#{i}", frame)
                i += 1
        finally:
            cap.release()


_POSE_ALIASES = {
    "t_s": ("time", "t", "t_s", "time_s"),
    "lat": ("lat", "latitude", "lat_deg"),
    "lon": ("lon", "lng", "longitude", "lon_deg"),
    "alt_m": ("alt", "alt_m", "altitude", "altitude_m", "rel_alt_m"),
    "heading_deg": ("heading", "heading_deg", "yaw", "yaw_deg"),
    "roll_deg": ("roll", "roll_deg"),
    "pitch_deg": ("pitch", "pitch_deg"),
    "sortie": ("sortie",),
    "waypoint": ("waypoint", "wp", "mission_item", "seq"),
}


@dataclass(frozen=True)
class PoseTrack:
    """Poses sorted by time; `at(t)` is the pose nearest in time (within `max_gap_s`)."""

    times_s: tuple[float, ...]
    poses: tuple[Pose, ...]
    max_gap_s: float = 1.0

    def at(self, t_s: float | None) -> Pose | None:
        if t_s is None or not self.times_s:
            return None
        i = bisect.bisect_left(self.times_s, t_s)
        best = min((j for j in (i - 1, i) if 0 <= j < len(self.times_s)), key=lambda j: abs(self.times_s[j] - t_s))
        return self.poses[best] if abs(self.times_s[best] - t_s) <= self.max_gap_s else None


def _num(row: dict[str, str], names: tuple[str, ...], cast: type, line: int, path: str) -> object:
    for n in names:
        if n in row and row[n] not in (None, ""):
            try:
                v = cast(float(row[n])) if cast is int else cast(row[n])
            except ValueError:
                raise SourceError(f"{path}:{line}: column {n!r} is not a number: {row[n]!r}") from None
            if isinstance(v, float) and not math.isfinite(v):
                raise SourceError(f"{path}:{line}: column {n!r} is not finite")
            return v
    return None


def read_pose_csv(path: str | os.PathLike[str], max_gap_s: float = 1.0) -> PoseTrack:
    """Parse a pose CSV with a header: time, lat, lon, alt, heading[, sortie, waypoint, roll, pitch]."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None:
                raise SourceError(f"{path}: empty pose CSV")
            header = {h.strip().lower() for h in reader.fieldnames}
            if not header & set(_POSE_ALIASES["t_s"]):
                raise SourceError(f"{path}: pose CSV needs a time column (time or t_s)")
            rows = []
            for line, raw in enumerate(reader, start=2):
                row = {(k or "").strip().lower(): (v or "").strip() for k, v in raw.items()}
                t = _num(row, _POSE_ALIASES["t_s"], float, line, str(path))
                if t is None:
                    raise SourceError(f"{path}:{line}: missing time")
                vals = {k: _num(row, names, int if k in ("sortie", "waypoint") else float, line, str(path))
                        for k, names in _POSE_ALIASES.items() if k != "t_s"}
                lat, lon = vals["lat"], vals["lon"]
                if lat is not None and not -90 <= lat <= 90 or lon is not None and not -180 <= lon <= 180:
                    raise SourceError(f"{path}:{line}: latitude/longitude out of range")
                rows.append((t, Pose(**vals)))
    except OSError as exc:
        raise SourceError(f"cannot read pose CSV {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise SourceError(f"{path}: pose CSV is not UTF-8 text") from None
    except csv.Error as exc:
        raise SourceError(f"{path}: malformed CSV: {exc}") from None
    rows.sort(key=lambda r: r[0])
    return PoseTrack(tuple(r[0] for r in rows), tuple(r[1] for r in rows), max_gap_s)
