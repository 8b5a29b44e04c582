"""Draw a policy's predicted future tool positions into a camera image (the paper's Fig. 6)."""

from __future__ import annotations

import numpy as np

from robot.interface import CameraFrame


def project_points(frame: CameraFrame, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of base-frame points and a mask of those in front of the camera."""
    pts = np.asarray(points_base, dtype=np.float64).reshape(-1, 3)
    world_to_cam = np.linalg.inv(frame.pose)
    cam = pts @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    in_front = cam[:, 2] > 1e-3
    z = np.where(in_front, cam[:, 2], 1.0)
    uv = (cam[:, :2] / z[:, None]) @ frame.K[:2, :2].T + frame.K[:2, 2]
    return uv, in_front


def draw_trajectory(frame: CameraFrame, points_base: np.ndarray, scale: int = 2) -> np.ndarray:
    """The frame's RGB, upscaled by ``scale``, with the points drawn as a line from blue (now) to red (future)."""
    import cv2

    img = cv2.resize(frame.rgb, (frame.width * scale, frame.height * scale), interpolation=cv2.INTER_NEAREST)
    uv, ok = project_points(frame, points_base)
    uv = uv * scale
    n = len(uv)
    for i in range(n - 1):
        if not (ok[i] and ok[i + 1]):
            continue
        t = i / max(n - 2, 1)
        color = (int(255 * t), 60, int(255 * (1 - t)))
        p0 = tuple(round(v) for v in uv[i])
        p1 = tuple(round(v) for v in uv[i + 1])
        if max(abs(v) for v in (*p0, *p1)) < 10_000:
            cv2.line(img, p0, p1, color, 1, cv2.LINE_AA)
    return img
