"""The scanner's one error hierarchy. Only `scanner.cli` turns these into messages and exit codes."""

from __future__ import annotations


class ScannerError(Exception):
    """Base of every error the scanner raises on purpose."""


class BadImage(ScannerError):
    """An image or video frame that cannot be read or is not a usable picture."""


class BadPayload(ScannerError):
    """A QR payload that fails validation (the pipeline reports these as data, not raises)."""


class BadParameter(ScannerError):
    """An option outside its domain: a bad regex, a negative size, tau_m without tag size."""


class BadCalibration(BadParameter):
    """A camera calibration file that cannot be read, is not OpenCV's calibration format, holds
    values no camera has, or was made for frames of another shape than the ones scanned."""


class SourceError(ScannerError):
    """A frame source (folder, video, pose CSV) that cannot be opened or parsed."""


class BadTwin(ScannerError):
    """A twin file that is unreadable, fails its schema, or cannot be merged with another.

    `pointer` is the JSON Pointer of the member that fails the schema, when one does."""

    def __init__(self, message: str, *, pointer: str | None = None) -> None:
        super().__init__(message)
        self.pointer = pointer


class DecoderUnavailable(ScannerError):
    """An optional decoder backend whose library is not installed (e.g. pyzbar without libzbar0)."""
