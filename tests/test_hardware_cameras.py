"""Cameras: cv2.VideoCapture on a video file the test writes, intrinsics, dropped frames and
sync skew in the rig, and the RealSense code path against a stand-in pyrealsense2 module."""

from __future__ import annotations

import json
import sys
import types

import cv2
import numpy as np
import pytest

from hardware.cameras import (
    CameraRig,
    OpenCVCamera,
    RealSenseCamera,
    SyntheticCamera,
    scale_intrinsics,
)
from hardware.clock import SimClock
from hardware.config import CameraConfig
from hardware.errors import CameraError, FrameDropped
from robot.model import DEFAULT_SPEC

N_FRAMES = 8


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """An MJPG .avi, 64x48: left half red, right half blue (RGB), green = 25 * frame index."""
    path = tmp_path_factory.mktemp("video") / "wrist.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    assert writer.isOpened()
    for i in range(N_FRAMES):
        rgb = np.zeros((48, 64, 3), np.uint8)
        rgb[:, :32, 0] = 230
        rgb[:, 32:, 2] = 230
        rgb[:, :, 1] = 25 * i
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def cam_cfg(path, **kw) -> CameraConfig:
    return CameraConfig(**{"name": "wrist_down", "kind": "opencv", "device": str(path), "width": 32, "height": 24,
                           **kw})


def test_video_file_frames_are_rgb_resized_and_in_order(video):
    cam = OpenCVCamera(cam_cfg(video), DEFAULT_SPEC, SimClock())
    cam.open()
    greens = []
    for _ in range(N_FRAMES):
        assert cam.grab()
        raw = cam.retrieve()
        assert raw.rgb.shape == (24, 32, 3) and raw.rgb.dtype == np.uint8 and raw.depth is None
        left, right = raw.rgb[:, :12].mean(axis=(0, 1)), raw.rgb[:, 20:].mean(axis=(0, 1))
        assert left[0] > 200 and left[2] < 40 and right[2] > 200 and right[0] < 40  # RGB, not BGR
        greens.append(raw.rgb[..., 1].mean())
    np.testing.assert_allclose(greens, 25 * np.arange(N_FRAMES), atol=6)
    assert not cam.grab() and cam.retrieve() is None  # the end of the file: no frame, never the old one
    np.testing.assert_allclose(cam.K, DEFAULT_SPEC.camera("wrist_down").intrinsics(32, 24))
    cam.close()


def test_intrinsics_file_is_scaled_to_the_output_size(video, tmp_path):
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    path = tmp_path / "k.json"
    path.write_text(json.dumps({"K": K.tolist(), "width": 640, "height": 480}))
    cam = OpenCVCamera(cam_cfg(video, intrinsics=str(path)), DEFAULT_SPEC, SimClock())
    cam.open()
    np.testing.assert_allclose(cam.K, [[25.0, 0, 15.5], [0, 25.0, 11.5], [0, 0, 1]])
    cam.close()
    np.testing.assert_allclose(scale_intrinsics(K, (640, 480), (640, 480)), K)
    path.write_text(json.dumps({"K": [[1, 2], [3, 4]], "width": 640, "height": 480}))
    with pytest.raises(CameraError, match="3x3"):
        OpenCVCamera(cam_cfg(video, intrinsics=str(path)), DEFAULT_SPEC, SimClock()).open()


def test_missing_camera_is_a_clear_error(tmp_path):
    with pytest.raises(CameraError, match="no such video device or file"):
        OpenCVCamera(cam_cfg(tmp_path / "none.avi"), DEFAULT_SPEC, SimClock()).open()
    (tmp_path / "garbage.avi").write_bytes(b"not a video")
    with pytest.raises(CameraError, match="cannot open"):
        OpenCVCamera(cam_cfg(tmp_path / "garbage.avi"), DEFAULT_SPEC, SimClock()).open()
    with pytest.raises(ValueError, match="no depth"):
        CameraConfig(name="wrist_up", kind="opencv", device="0", depth=True)


def test_rig_pairs_frames_and_stops_after_consecutive_drops(video):
    clock = SimClock(5.0)
    up = SyntheticCamera(CameraConfig("wrist_up", "synthetic", width=32, height=24, depth=True), DEFAULT_SPEC, clock)
    down = OpenCVCamera(cam_cfg(video), DEFAULT_SPEC, clock)
    rig = CameraRig([up, down], max_skew_s=0.01, max_consecutive_drops=3)
    rig.open()
    pose = {"wrist_up": np.eye(4), "wrist_down": np.eye(4)}
    for _ in range(N_FRAMES):
        frames = rig.capture(pose, t0=4.0)
        assert set(frames) == {"wrist_up", "wrist_down"}
        assert frames["wrist_up"].depth.shape == (24, 32) and frames["wrist_down"].timestamp == pytest.approx(1.0)
    # The video has ended: misses are reported, then the camera is declared failed.
    for _ in range(2):
        with pytest.raises(FrameDropped, match="wrist_down"):
            rig.capture(pose)
    with pytest.raises(CameraError, match="wrist_down dropped 3 frames in a row") as info:
        rig.capture(pose)
    assert not isinstance(info.value, FrameDropped)
    rig.close()


def test_rig_refuses_frames_grabbed_too_far_apart():
    clock = SimClock()
    cams = [SyntheticCamera(CameraConfig(n, "synthetic", width=8, height=6, depth=n == "wrist_up"), DEFAULT_SPEC, clock)
            for n in ("wrist_up", "wrist_down")]
    slow_grab = cams[1].grab

    def late():  # the second camera's grab completes 30 ms after the first
        clock.advance(0.03)
        return slow_grab()

    cams[1].grab = late
    rig = CameraRig(cams, max_skew_s=0.02, max_consecutive_drops=5)
    rig.open()
    with pytest.raises(FrameDropped, match="30.0 ms apart"):
        rig.capture({"wrist_up": np.eye(4), "wrist_down": np.eye(4)})
    assert rig.last_skew_s == pytest.approx(0.03)


# ---- RealSense through a stand-in module with the pyrealsense2 API --------------------------------
class _Frame:
    def __init__(self, data):
        self._data = data

    def get_data(self):
        return self._data

    def __bool__(self):
        return True


class _FrameSet:
    def __init__(self, number, w, h):
        self.number = number
        self.color = _Frame(np.full((h, w, 3), number % 256, np.uint8))
        self.depth = _Frame(np.full((h, w), 250, np.uint16))

    def get_frame_number(self):
        return self.number

    def get_color_frame(self):
        return self.color

    def get_depth_frame(self):
        return self.depth


def fake_realsense(numbers):
    rs = types.ModuleType("pyrealsense2")
    rs.stream = types.SimpleNamespace(color="color", depth="depth")
    rs.format = types.SimpleNamespace(rgb8="rgb8", z16="z16")
    log = {"streams": [], "stopped": False}

    class config:
        def enable_device(self, serial):
            log["serial"] = serial

        def enable_stream(self, *args):
            log["streams"].append(args)

    class pipeline:
        def start(self, cfg):
            intr = types.SimpleNamespace(fx=380.0, fy=381.0, ppx=321.0, ppy=239.0, width=640, height=480)
            sensor = types.SimpleNamespace(get_depth_scale=lambda: 1e-4)
            device = types.SimpleNamespace(first_depth_sensor=lambda: sensor)
            stream = types.SimpleNamespace(as_video_stream_profile=lambda: types.SimpleNamespace(
                get_intrinsics=lambda: intr))
            return types.SimpleNamespace(get_device=lambda: device, get_stream=lambda s: stream)

        def try_wait_for_frames(self, timeout_ms):
            n = next(numbers, None)
            return (False, None) if n is None else (True, _FrameSet(n, 640, 480))

        def stop(self):
            log["stopped"] = True

    class align:
        def __init__(self, to):
            assert to == "color"

        def process(self, frames):
            return frames

    rs.config, rs.pipeline, rs.align = config, pipeline, align
    return rs, log


def test_realsense_path_with_a_stand_in_sdk(monkeypatch):
    rs, log = fake_realsense(iter([10, 11, 11, 12]))
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    cfg = CameraConfig("wrist_up", "realsense", device="123456", width=320, height=240, depth=True)
    cam = RealSenseCamera(cfg, DEFAULT_SPEC, SimClock())
    cam.open()
    assert log["serial"] == "123456" and [s[0] for s in log["streams"]] == ["color", "depth"]
    np.testing.assert_allclose(cam.K, scale_intrinsics(np.array([[380.0, 0, 321], [0, 381, 239], [0, 0, 1]]),
                                                       (640, 480), (320, 240)))
    assert cam.grab()
    raw = cam.retrieve()
    assert raw.rgb.shape == (240, 320, 3) and raw.rgb[0, 0, 0] == 10
    np.testing.assert_allclose(raw.depth, 0.025)  # 250 units * 1e-4 m
    assert cam.grab() and cam.retrieve().rgb[0, 0, 0] == 11
    assert not cam.grab()  # frame 11 again: not a new image
    assert cam.grab() and cam.retrieve().rgb[0, 0, 0] == 12
    assert not cam.grab()  # timeout
    cam.close()
    assert log["stopped"]


def test_realsense_without_sdk_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    cam = RealSenseCamera(CameraConfig("wrist_up", "realsense", depth=True), DEFAULT_SPEC, SimClock())
    with pytest.raises(CameraError, match="hardware extra"):
        cam.open()
