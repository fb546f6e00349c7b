from __future__ import annotations

import cv2
import pytest

from scanner.pipeline import Pipeline, PipelineConfig

cv2.setNumThreads(1)


@pytest.fixture(scope="session")
def pipeline() -> Pipeline:
    return Pipeline(PipelineConfig(tag_size_m=0.2))
