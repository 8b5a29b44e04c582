"""Camera rendering with PyBullet's tiny renderer from an optical-frame pose (OpenCV convention).

View: eye at the optical frame's origin, looking along its +z, image up along its -y.
Projection: the camera spec's vertical field of view and near/far planes, so the returned
intrinsics ``K`` (``CameraSpec.intrinsics``) match the image. Depth is linearised from the
z-buffer: ``far·near / (far − (far − near)·z)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.model import CameraSpec
from sim.scene import LightSpec


@dataclass(frozen=True)
class RenderResult:
    rgb: np.ndarray  # H×W×3 uint8
    depth: np.ndarray  # H×W float32 metres (linear, along the optical axis)
    seg: np.ndarray | None  # H×W int32: objectUid + ((linkIndex + 1) << 24), -1 background


def view_matrix(p: Any, T: np.ndarray) -> list[float]:
    eye = T[:3, 3]
    forward = T[:3, 2]
    up = -T[:3, 1]
    return list(p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), up.tolist()))


def projection_matrix(p: Any, cam: CameraSpec, width: int, height: int) -> list[float]:
    return list(p.computeProjectionMatrixFOV(fov=cam.fov_v_deg, aspect=width / height, nearVal=cam.near,
                                             farVal=cam.far))


def render(p: Any, T: np.ndarray, cam: CameraSpec, width: int, height: int, light: LightSpec,
           segmentation: bool = False, shadows: bool = False) -> RenderResult:
    """Render one camera through the tiny renderer (CPU); noise-free."""
    flags = p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if segmentation else p.ER_NO_SEGMENTATION_MASK
    _, _, rgba, zbuf, seg = p.getCameraImage(
        width, height, viewMatrix=view_matrix(p, T), projectionMatrix=projection_matrix(p, cam, width, height),
        renderer=p.ER_TINY_RENDERER, lightDirection=list(light.direction), lightColor=list(light.color),
        lightDistance=2.0, shadow=int(shadows), lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse,
        lightSpecularCoeff=light.specular, flags=flags)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
    z = np.asarray(zbuf, dtype=np.float64).reshape(height, width)
    far, near = cam.far, cam.near
    depth = (far * near / (far - (far - near) * z)).astype(np.float32)
    seg_arr = np.asarray(seg, dtype=np.int64).reshape(height, width).astype(np.int32) if segmentation else None
    return RenderResult(rgb=rgb, depth=depth, seg=seg_arr)


def add_noise(rgb: np.ndarray, depth: np.ndarray | None, rng: np.random.Generator, rgb_std: float,
              depth_rel: float, far: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Seeded sensor noise: Gaussian pixel noise; depth noise proportional to depth, none past ``far``."""
    noisy = rgb
    if rgb_std > 0:  # in place: the same values as clip(rgb + noise) with two fewer temporaries
        n = rng.normal(0.0, rgb_std, rgb.shape)
        n += rgb
        np.clip(n, 0, 255, out=n)
        noisy = n.astype(np.uint8)
    d = depth
    if depth is not None and depth_rel > 0:
        f = rng.normal(0.0, depth_rel, depth.shape)
        f += 1.0
        d = depth * f.astype(np.float32)
        d = np.where(depth >= 0.999 * far, depth, d).astype(np.float32)
    return noisy, d
