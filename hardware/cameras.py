"""Wrist cameras: OpenCV (USB webcams, video files), Intel RealSense, and a synthetic test pattern.

Each :class:`Camera` splits a capture into :meth:`~Camera.grab` (latch a frame, fast) and
:meth:`~Camera.retrieve` (decode it), so that :class:`CameraRig` can latch every camera first
and decode afterwards: the frames of one control step are taken as close together as the
drivers allow. The rig checks the spread of the grab times, counts dropped frames per camera
and raises :class:`~hardware.errors.FrameDropped` for a miss (the caller holds the arm) and
:class:`~hardware.errors.CameraError` after too many misses in a row. It never hands back an
old frame as a new one.

Intrinsics come from a JSON file (``{"K": 3x3, "width": W, "height": H}``, e.g. from an
OpenCV calibration), else from the device (RealSense), else from the spec's camera model; K
is rescaled when frames are resized to the configured size.
"""

from __future__ import annotations

import abc
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hardware.clock import Clock
from hardware.config import CameraConfig
from hardware.errors import CameraError, FrameDropped
from robot.interface import CameraFrame
from robot.model import ScaraSpec

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class RawFrame:
    rgb: np.ndarray
    depth: np.ndarray | None
    timestamp: float  # clock time of the grab


def scale_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """Rescale a pinhole matrix from a (width, height) image to another (pixel centres at integers)."""
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    K = np.asarray(K, dtype=np.float64).copy()
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


def load_intrinsics(path: Path | str) -> tuple[np.ndarray, tuple[int, int]]:
    """K and the (width, height) it was calibrated at, from a JSON file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        K = np.asarray(data["K"], dtype=np.float64)
        size = (int(data["width"]), int(data["height"]))
    except FileNotFoundError:
        raise CameraError(f"no intrinsics file {path}") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise CameraError(f"{path}: malformed intrinsics file ({exc})") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CameraError(f"{path}: K must be a finite 3x3 matrix with positive focal lengths")
    return K, size


class Camera(abc.ABC):
    """One camera delivering RGB (and maybe depth) at the configured size."""

    def __init__(self, cfg: CameraConfig, spec: ScaraSpec, clock: Clock) -> None:
        spec.camera(cfg.name)  # an unknown camera name raises
        self.cfg = cfg
        self.spec = spec
        self.clock = clock
        self._K: np.ndarray | None = None
        self._grab_time: float | None = None

    @property
    def name(self) -> str:
        return self.cfg.name

    @property
    def size(self) -> tuple[int, int]:
        return self.cfg.width, self.cfg.height

    @property
    def has_depth(self) -> bool:
        return self.cfg.depth

    @property
    def K(self) -> np.ndarray:
        if self._K is None:
            raise CameraError(f"camera {self.name} is not open")
        return self._K

    def _init_intrinsics(self, device_K: np.ndarray | None = None,
                         device_size: tuple[int, int] | None = None) -> None:
        if self.cfg.intrinsics:
            K, size = load_intrinsics(self.cfg.intrinsics)
            self._K = scale_intrinsics(K, size, self.size)
        elif device_K is not None and device_size is not None:
            self._K = scale_intrinsics(device_K, device_size, self.size)
        else:
            self._K = self.spec.camera(self.name).intrinsics(*self.size)

    def _fit(self, rgb: np.ndarray, depth: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        """Resize to the configured size (area for colour, nearest for depth)."""
        import cv2

        w, h = self.size
        if rgb.shape[1] != w or rgb.shape[0] != h:
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
            if depth is not None:
                depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        return np.ascontiguousarray(rgb, dtype=np.uint8), depth

    @abc.abstractmethod
    def open(self) -> None: ...

    @abc.abstractmethod
    def grab(self) -> bool:
        """Latch the next frame; False if none came."""

    @abc.abstractmethod
    def retrieve(self) -> RawFrame | None:
        """Decode the latched frame; None if it cannot be decoded."""

    @abc.abstractmethod
    def close(self) -> None: ...


class OpenCVCamera(Camera):
    """A USB camera (``device`` = index) or a video file (``device`` = path) via cv2.VideoCapture."""

    def __init__(self, cfg: CameraConfig, spec: ScaraSpec, clock: Clock) -> None:
        super().__init__(cfg, spec, clock)
        self._cap: Any = None

    def open(self) -> None:
        import cv2

        dev: int | str = int(self.cfg.device) if str(self.cfg.device).isdigit() else str(self.cfg.device)
        if dev == "":
            raise CameraError(f"camera {self.name}: no device given (an index such as 0, or a video path)")
        if isinstance(dev, str) and not Path(dev).exists():
            raise CameraError(f"camera {self.name}: no such video device or file {dev}")
        cap = cv2.VideoCapture(dev)
        if not cap.isOpened():
            raise CameraError(f"camera {self.name}: cv2.VideoCapture cannot open {dev!r}")
        if isinstance(dev, int):
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.cfg.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.cfg.height)
            cap.set(cv2.CAP_PROP_FPS, self.cfg.fps)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # keep the newest frame, not a queue of old ones
        native = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self._cap = cap
        self._init_intrinsics()
        log.info("camera %s: opened %r (%dx%d native, delivering %dx%d)", self.name, dev, *native, *self.size)

    def grab(self) -> bool:
        ok = bool(self._cap.grab())
        self._grab_time = self.clock.now() if ok else None
        return ok

    def retrieve(self) -> RawFrame | None:
        import cv2

        if self._grab_time is None:
            return None
        ok, bgr = self._cap.retrieve()
        t, self._grab_time = self._grab_time, None
        if not ok or bgr is None or bgr.ndim != 3:
            return None
        rgb, _ = self._fit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), None)
        return RawFrame(rgb, None, t)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class RealSenseCamera(Camera):
    """An Intel RealSense (the D405 on the upper wrist) via ``pyrealsense2``; depth aligned to colour."""

    def __init__(self, cfg: CameraConfig, spec: ScaraSpec, clock: Clock, timeout_ms: int = 200) -> None:
        super().__init__(cfg, spec, clock)
        self.timeout_ms = int(timeout_ms)
        self._rs: Any = None
        self._pipe: Any = None
        self._align: Any = None
        self._frames: Any = None
        self._depth_scale = 0.001
        self._last_number: int | None = None

    def open(self) -> None:
        try:
            import pyrealsense2 as rs  # deferred: the hardware extra
        except ImportError as exc:
            raise CameraError("pyrealsense2 is not installed; install the hardware extra: "
                              "pip install -e '.[hardware]'") from exc
        self._rs = rs
        config = rs.config()
        if self.cfg.device:
            config.enable_device(str(self.cfg.device))
        config.enable_stream(rs.stream.color, self.cfg.width, self.cfg.height, rs.format.rgb8, self.cfg.fps)
        if self.cfg.depth:
            config.enable_stream(rs.stream.depth, self.cfg.width, self.cfg.height, rs.format.z16, self.cfg.fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(config)
        except RuntimeError as exc:
            raise CameraError(f"camera {self.name}: cannot start RealSense {self.cfg.device or '(first found)'}: "
                              f"{exc}") from exc
        self._pipe = pipe
        if self.cfg.depth:
            self._depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
            self._align = rs.align(rs.stream.color)
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
        self._init_intrinsics(K, (int(intr.width), int(intr.height)))
        log.info("camera %s: RealSense started (%dx%d @ %d fps, depth %s)", self.name, self.cfg.width,
                 self.cfg.height, self.cfg.fps, self.cfg.depth)

    def grab(self) -> bool:
        ok, frames = self._pipe.try_wait_for_frames(self.timeout_ms)
        if not ok:
            self._frames = None
            return False
        number = int(frames.get_frame_number())
        if self._last_number is not None and number == self._last_number:
            self._frames = None  # the same frame again: not a new image
            return False
        self._last_number = number
        self._frames = frames
        self._grab_time = self.clock.now()
        return True

    def retrieve(self) -> RawFrame | None:
        frames, self._frames = self._frames, None
        if frames is None:
            return None
        if self._align is not None:
            frames = self._align.process(frames)
        color = frames.get_color_frame()
        if not color:
            return None
        rgb = np.asanyarray(color.get_data()).copy()
        depth = None
        if self.cfg.depth:
            d = frames.get_depth_frame()
            if not d:
                return None
            depth = np.asanyarray(d.get_data()).astype(np.float32) * self._depth_scale
        rgb, depth = self._fit(rgb, depth)
        return RawFrame(rgb, depth, float(self._grab_time))

    def close(self) -> None:
        if self._pipe is not None:
            try:
                self._pipe.stop()
            finally:
                self._pipe = None


class SyntheticCamera(Camera):
    """A moving test pattern (and a flat depth plane) for dry runs without cameras."""

    def __init__(self, cfg: CameraConfig, spec: ScaraSpec, clock: Clock) -> None:
        super().__init__(cfg, spec, clock)
        self._count = 0
        self._opened = False

    def open(self) -> None:
        self._opened = True
        self._init_intrinsics()

    def grab(self) -> bool:
        if not self._opened:
            return False
        self._count += 1
        self._grab_time = self.clock.now()
        return True

    def retrieve(self) -> RawFrame | None:
        if self._grab_time is None:
            return None
        w, h = self.size
        x = np.arange(w, dtype=np.int64)[None, :]
        y = np.arange(h, dtype=np.int64)[:, None]
        rgb = np.stack([(x * 255 // max(w - 1, 1) + 0 * y) % 256,
                        (y * 255 // max(h - 1, 1) + 0 * x) % 256,
                        np.full((h, w), (7 * self._count) % 256)], axis=-1).astype(np.uint8)
        depth = np.full((h, w), 0.3, np.float32) if self.cfg.depth else None
        t, self._grab_time = self._grab_time, None
        return RawFrame(rgb, depth, t)

    def close(self) -> None:
        self._opened = False


CAMERA_CLASSES: dict[str, type[Camera]] = {"opencv": OpenCVCamera, "realsense": RealSenseCamera,
                                           "synthetic": SyntheticCamera}


def make_camera(cfg: CameraConfig, spec: ScaraSpec, clock: Clock) -> Camera:
    return CAMERA_CLASSES[cfg.kind](cfg, spec, clock)


class CameraRig:
    """The wrist cameras of one arm, captured together once per control step."""

    def __init__(self, cameras: Sequence[Camera], max_skew_s: float = 0.02,
                 max_consecutive_drops: int = 3) -> None:
        names = [c.name for c in cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")
        if max_skew_s <= 0 or max_consecutive_drops < 1:
            raise ValueError("max_skew_s must be positive and max_consecutive_drops at least 1")
        self.cameras = tuple(cameras)
        self.max_skew_s = float(max_skew_s)
        self.max_consecutive_drops = int(max_consecutive_drops)
        self.misses = {n: 0 for n in names}
        self.total_drops = 0
        self.last_skew_s = 0.0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def open(self) -> None:
        opened: list[Camera] = []
        try:
            for cam in self.cameras:
                cam.open()
                opened.append(cam)
        except Exception:
            for cam in opened:
                cam.close()
            raise

    def close(self) -> None:
        for cam in self.cameras:
            try:
                cam.close()
            except Exception as exc:  # noqa: BLE001 - closing must never mask the error that got us here
                log.warning("closing camera %s: %s", cam.name, exc)

    def capture(self, poses: dict[str, np.ndarray], t0: float = 0.0) -> dict[str, CameraFrame]:
        """Grab every camera, then decode; frames carry ``poses`` and timestamps relative to ``t0``.

        Raises :class:`FrameDropped` if any camera missed (or the grabs were further apart
        than ``max_skew_s``), :class:`CameraError` once one has missed too often in a row.
        """
        grabbed = {c.name: c.grab() for c in self.cameras}
        raws = {c.name: (c.retrieve() if grabbed[c.name] else None) for c in self.cameras}
        missed = [n for n, r in raws.items() if r is None]
        stamps = [r.timestamp for r in raws.values() if r is not None]
        self.last_skew_s = (max(stamps) - min(stamps)) if len(stamps) > 1 else 0.0
        reason = f"no frame from {missed}" if missed else ""
        if not missed and self.last_skew_s > self.max_skew_s:
            missed = list(raws)
            reason = f"grabs {self.last_skew_s * 1e3:.1f} ms apart (limit {self.max_skew_s * 1e3:.1f} ms)"
        for n in self.misses:
            self.misses[n] = self.misses[n] + 1 if n in missed else 0
        if missed:
            self.total_drops += 1
            worst = max(missed, key=lambda n: self.misses[n])
            if self.misses[worst] >= self.max_consecutive_drops:
                raise CameraError(f"camera {worst} dropped {self.misses[worst]} frames in a row ({reason})")
            raise FrameDropped(f"frame dropped: {reason}")
        frames = {}
        for cam in self.cameras:
            raw = raws[cam.name]
            frames[cam.name] = CameraFrame(rgb=raw.rgb, K=cam.K, pose=poses[cam.name], depth=raw.depth,
                                           timestamp=raw.timestamp - t0)
        return frames
