"""`yard-scan run`'s options become one checked `DaemonConfig`; bad values are one line and exit 2."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from scanner.cli import build_parser
from scanner.cli import main as yard_scan
from scanner.cli_run import daemon_config_from_args
from scanner.daemon_config import (
    CoreConfig,
    DaemonConfig,
    MavlinkConfig,
    OutputConfig,
    UploadConfig,
    VideoConfig,
)
from scanner.errors import BadParameter


def config_of(*argv: str) -> DaemonConfig:
    return daemon_config_from_args(build_parser().parse_args(["run", *argv]))


def test_the_defaults_of_the_cli_are_the_defaults_of_the_config() -> None:
    config = config_of("--source", "cam.mp4")
    assert config == DaemonConfig(OutputConfig(Path("twin.json")),
                                  video=VideoConfig(source="cam.mp4", estimate_latency=True),
                                  mavlink=MavlinkConfig(url="udpin://127.0.0.1:14550"))
    assert config.core == CoreConfig() and config.upload == UploadConfig()
    assert config.outbox_dir == Path("twin.json.outbox")


def test_every_option_lands_in_its_field(tmp_path: Path) -> None:
    out = tmp_path / "run" / "twin.json"
    config = config_of("--source", "rtsp://u:p@cam/1", "--mavlink", "None", "--sysid", "3", "--compid", "1",
                       "--out", str(out), "--snapshot-s", "2", "--flight-log", "fl.jsonl", "--process-on-ground",
                       "--fresh", "--upload", "https://w.example/twins", "--token-file", "tok",
                       "--outbox", "ob", "--flush-timeout-s", "0", "--pace-fps", "12.5", "--latency-ms", "250",
                       "--max-yaw-rate-deg-s", "30", "--max-frames", "7", "--tag-height-m", "2",
                       "--tag-size-m", "0.3", "--tau-m", "0.5", "--id-pattern", "^X", "--hfov-deg", "60",
                       "--readout-ms", "30", "--ring-threshold-sides", "1.6", "--scan-bands", "3")
    assert config.output == OutputConfig(out, snapshot_s=2.0, fresh=True)
    assert config.video == VideoConfig(source="rtsp://u:p@cam/1", pace_fps=12.5, latency_s=0.25,
                                       estimate_latency=False, max_yaw_rate_deg_s=30.0,
                                       process_on_ground=True, max_frames=7)
    assert config.mavlink == MavlinkConfig(url=None, sysid=3, compid=1)
    assert config.upload == UploadConfig(url="https://w.example/twins", token_file=Path("tok"),
                                         outbox_dir=Path("ob"), flush_timeout_s=0.0)
    assert config.core == CoreConfig(tag_size_m=0.3, tag_height_m=2.0, tau_m=0.5, id_pattern="^X", hfov_deg=60.0,
                                     readout_s=0.03, ring_threshold_sides=1.6, scan_bands=3)
    assert config.core.pipeline().readout_s == 0.03 and config.core.pipeline().scan_bands == 3
    assert config.core.pipeline().rings.threshold_sides == 1.6
    assert config.flight_log_path == Path("fl.jsonl") and config.outbox_dir == Path("ob")
    assert "u:p" not in repr(config)  # a stream URL's credentials stay out of logs


def test_the_config_is_frozen() -> None:
    config = DaemonConfig(OutputConfig(Path("t.json")))
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.output.snapshot_s = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(("make", "message"), [
    (lambda: OutputConfig(Path("t"), snapshot_s=0.0), "snapshot_s must be a positive number"),
    (lambda: OutputConfig(Path("t"), status_s=float("nan")), "status_s must be a positive number"),
    (lambda: VideoConfig(pace_fps=-1.0), "pace_fps"),
    (lambda: VideoConfig(latency_s=11.0), "latency_s must lie in [0, 10] s"),
    (lambda: VideoConfig(max_yaw_rate_deg_s=0.0), "max_yaw_rate_deg_s"),
    (lambda: VideoConfig(max_frames=0), "max_frames must be at least 1"),
    (lambda: VideoConfig(source=" "), "video source must not be empty"),
    (lambda: MavlinkConfig(url="http://x"), "MAVLink"),
    (lambda: MavlinkConfig(sysid=256), "sysid must lie in 1..255"),
    (lambda: MavlinkConfig(compid=0), "compid must lie in 1..255"),
    (lambda: UploadConfig(url="ftp://x"), "http"),
    (lambda: UploadConfig(flush_timeout_s=-1.0), "flush_timeout_s"),
    (lambda: CoreConfig(tau_px=0.0), "tau_px must be positive"),
    (lambda: CoreConfig(hfov_deg=200.0), "hfov_deg must lie in [1, 170]"),
    (lambda: CoreConfig(id_pattern="("), "pattern"),
    (lambda: CoreConfig(tag_height_m=float("inf")), "tag_height_m"),
    (lambda: CoreConfig(ring_threshold_sides=-1.0), "ring threshold must be a positive number"),
])
def test_a_value_out_of_its_domain_is_refused_when_the_config_is_made(make, message: str) -> None:
    with pytest.raises(BadParameter) as info:
        make()
    assert message in str(info.value)


@pytest.mark.parametrize(("argv", "message"), [
    (["--snapshot-s", "-1"], "snapshot_s must be a positive number"),
    (["--latency-ms", "fast"], "--latency-ms must be a number of milliseconds or 'auto'"),
    (["--latency-ms", "20000"], "latency_s must lie in [0, 10] s"),
    (["--max-yaw-rate-deg-s", "-5"], "max_yaw_rate_deg_s"),
    (["--compid", "300"], "compid must lie in 1..255"),
    (["--tau-px", "0"], "tau_px must be positive"),
    (["--readout-ms", "-3"], "rolling shutter readout must be 0 to 1000 ms"),
    (["--ring-threshold-sides", "inf"], "ring threshold must be a positive number"),
    (["--scan-bands", "-2"], "scan bands must be a whole number"),
])
def test_bad_options_are_one_line_and_exit_2_before_anything_is_opened(tmp_path: Path, capsys, argv, message) -> None:
    out = tmp_path / "sub" / "twin.json"
    assert yard_scan(["run", "--source", "/nonexistent.mp4", "--mavlink", "none", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not out.parent.exists()
