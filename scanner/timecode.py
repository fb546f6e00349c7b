"""A burnt-in capture timecode: the vehicle time a frame's pose belongs to, drawn into the frame.

The MJPEG stream carries no capture time that `cv2.VideoCapture` exposes, so the camera
(`sitl.stream`) paints one into the image, as broadcast cameras burn in SMPTE timecode, and
the daemon's frame reader reads it back. Pure functions on numpy images; shared by both ends.

Layout: one row of `CELLS` square cells at the top-left corner (pixel (0, 0)), each cell
`cell_px(width)` pixels wide (width // 240, at least 8: 8 px at 1920, 16 px at 3840), so cells
line up with JPEG's 8×8 blocks. A cell is black (0) for bit 0 and white (255) for bit 1:

    start 1011 | 32-bit value, MSB first | CRC-8 (poly 0x07) of the 4 value bytes | stop 0100

The value is the MAVLink GLOBAL_POSITION_INT ``time_boot_ms`` of the pose the frame was
rendered from. A one-cell-high strip has no QR finder pattern (three nested 7×7 squares),
so the tag decoder cannot take it for a tag. Decoding samples the centre 2×2 pixels of each
cell; a cell whose grey level lies between `DARK_MAX` and `LIGHT_MIN`, a wrong start/stop
pattern or a CRC mismatch rejects the whole code (returns None), so JPEG damage or scenery in
the corner is never read as a time.
"""

from __future__ import annotations

import numpy as np

START_BITS = (1, 0, 1, 1)
STOP_BITS = (0, 1, 0, 0)
VALUE_BITS = 32
CRC_BITS = 8
CELLS = len(START_BITS) + VALUE_BITS + CRC_BITS + len(STOP_BITS)  # 48
DARK_MAX = 80  # a sampled cell darker than this is a 0 ...
LIGHT_MIN = 175  # ... brighter than this a 1; anything between rejects the code
MIN_CELL_PX = 8


def cell_px(width_px: int) -> int:
    """The side of one cell for a frame `width_px` wide."""
    return max(MIN_CELL_PX, width_px // 240)


def region_px(width_px: int) -> tuple[int, int]:
    """(width, height) in pixels of the corner strip the code covers."""
    c = cell_px(width_px)
    return CELLS * c, c


def crc8(data: bytes) -> int:
    """CRC-8 with polynomial 0x07 (CRC-8/SMBUS), initial value 0."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def code_bits(value: int) -> list[int]:
    """The `CELLS` bits that encode `value` (an unsigned 32-bit integer)."""
    if not 0 <= value < 1 << VALUE_BITS:
        raise ValueError(f"timecode value must be an unsigned 32-bit integer, got {value}")
    crc = crc8(value.to_bytes(4, "big"))
    data = [(value >> (VALUE_BITS - 1 - i)) & 1 for i in range(VALUE_BITS)]
    check = [(crc >> (CRC_BITS - 1 - i)) & 1 for i in range(CRC_BITS)]
    return [*START_BITS, *data, *check, *STOP_BITS]


def draw_timecode(image: np.ndarray, value: int) -> np.ndarray:
    """Paint the code for `value` into the top-left corner of `image` (in place) and return it."""
    h, w = image.shape[:2]
    c = cell_px(w)
    if CELLS * c > w or c > h:
        raise ValueError(f"a {w}x{h} frame is too small for a timecode")
    for i, bit in enumerate(code_bits(value)):
        image[0:c, i * c:(i + 1) * c] = 255 if bit else 0
    return image


def read_timecode(image: np.ndarray) -> int | None:
    """The value coded in `image`'s top-left corner, or None if there is no valid code."""
    if image.ndim not in (2, 3):
        return None
    h, w = image.shape[:2]
    c = cell_px(w)
    if CELLS * c > w or c > h:
        return None
    y = c // 2
    xs = np.arange(CELLS) * c + c // 2
    patch = image[y - 1:y + 1, :CELLS * c]
    if patch.ndim == 3:
        patch = patch.mean(axis=2)
    levels = (patch[:, xs - 1].astype(np.float32) + patch[:, xs]).mean(axis=0) / 2.0
    if np.any((levels > DARK_MAX) & (levels < LIGHT_MIN)):
        return None
    bits = [int(v >= LIGHT_MIN) for v in levels]
    n_start, n_stop = len(START_BITS), len(STOP_BITS)
    if tuple(bits[:n_start]) != START_BITS or tuple(bits[-n_stop:]) != STOP_BITS:
        return None
    value = int("".join(map(str, bits[n_start:n_start + VALUE_BITS])), 2)
    crc = int("".join(map(str, bits[n_start + VALUE_BITS:n_start + VALUE_BITS + CRC_BITS])), 2)
    return value if crc8(value.to_bytes(4, "big")) == crc else None
