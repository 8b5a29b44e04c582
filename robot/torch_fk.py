"""Batched, differentiable forward kinematics in torch, read from the same URDF as Pinocchio.

The learned pipeline uses it for end-pose labels and end-pose losses. It walks the URDF's
kinematic chain from ``base_link`` to a frame (default ``tcp``) and composes homogeneous
transforms, so any change to the model reaches Pinocchio and torch alike.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import torch

from robot.model import JOINT_DIM, JOINT_NAMES, TCP_FRAME, URDF_PATH


@dataclass(frozen=True)
class ChainJoint:
    """One URDF joint on the chain: fixed origin, then motion along/about ``axis``."""

    name: str
    kind: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    q_index: int | None  # index into [j1, j2, j3, j4], None for fixed


def _floats(text: str | None, default: str) -> tuple[float, float, float]:
    vals = tuple(float(v) for v in (text or default).split())
    if len(vals) != 3:
        raise ValueError(f"expected three numbers, got {text!r}")
    return vals  # type: ignore[return-value]


def parse_chain(urdf_path: Path | str = URDF_PATH, frame: str = TCP_FRAME) -> list[ChainJoint]:
    """The joints from the root link to ``frame``, in order."""
    root = ET.parse(str(urdf_path)).getroot()
    by_child = {}
    for j in root.findall("joint"):
        by_child[j.find("child").get("link")] = j
    links = {link.get("name") for link in root.findall("link")}
    if frame not in links:
        raise ValueError(f"frame {frame!r} is not a link of {urdf_path}")
    chain: list[ChainJoint] = []
    link = frame
    while link in by_child:
        j = by_child[link]
        origin = j.find("origin")
        axis = j.find("axis")
        name = j.get("name")
        kind = j.get("type")
        if kind not in ("fixed", "revolute", "prismatic", "continuous"):
            raise ValueError(f"joint {name}: unsupported type {kind}")
        q_index = JOINT_NAMES.index(name) if name in JOINT_NAMES else None
        if kind != "fixed" and q_index is None:
            raise ValueError(f"moving joint {name} on the chain to {frame} is not an arm joint")
        chain.append(ChainJoint(
            name=name, kind=kind,
            xyz=_floats(origin.get("xyz") if origin is not None else None, "0 0 0"),
            rpy=_floats(origin.get("rpy") if origin is not None else None, "0 0 0"),
            axis=_floats(axis.get("xyz") if axis is not None else None, "1 0 0"),
            q_index=q_index))
        link = j.find("parent").get("link")
    return chain[::-1]


def _rpy_matrix(rpy: tuple[float, float, float]) -> list[list[float]]:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]


def _axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues rotation matrices (..., 3, 3) about a unit axis."""
    x, y, z = axis
    c, s = torch.cos(angle), torch.sin(angle)
    v = 1.0 - c
    rows = [[c + x * x * v, x * y * v - z * s, x * z * v + y * s],
            [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
            [z * x * v - y * s, z * y * v + x * s, c + z * z * v]]
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


class TorchFK(torch.nn.Module):
    """``forward(q: (..., 4)) -> (..., 6)`` end poses; :meth:`transform` gives 4×4 poses."""

    def __init__(self, urdf_path: Path | str = URDF_PATH, frame: str = TCP_FRAME) -> None:
        super().__init__()
        self.frame = frame
        self.chain = parse_chain(urdf_path, frame)
        origins = torch.zeros(len(self.chain), 4, 4, dtype=torch.float64)
        for i, j in enumerate(self.chain):
            origins[i, :3, :3] = torch.tensor(_rpy_matrix(j.rpy), dtype=torch.float64)
            origins[i, :3, 3] = torch.tensor(j.xyz, dtype=torch.float64)
            origins[i, 3, 3] = 1.0
        self.register_buffer("origins", origins)
        axes = torch.tensor([j.axis for j in self.chain], dtype=torch.float64)
        self.register_buffer("axes", axes / axes.norm(dim=-1, keepdim=True))

    def transform(self, q: torch.Tensor) -> torch.Tensor:
        """4×4 poses (..., 4, 4) of the frame for joints ``q`` (..., 4)."""
        if q.shape[-1] != JOINT_DIM:
            raise ValueError(f"q must end in dimension {JOINT_DIM}, got shape {tuple(q.shape)}")
        batch = q.shape[:-1]
        dtype = q.dtype
        T = torch.eye(4, dtype=dtype, device=q.device).expand(*batch, 4, 4)
        for i, j in enumerate(self.chain):
            T = T @ self.origins[i].to(dtype)
            if j.q_index is None:
                continue
            qi = q[..., j.q_index]
            axis = self.axes[i].to(dtype)
            M = torch.eye(4, dtype=dtype, device=q.device).repeat(*batch, 1, 1)
            if j.kind == "prismatic":
                M[..., :3, 3] = axis * qi.unsqueeze(-1)
            else:
                M[..., :3, :3] = _axis_angle(axis, qi)
            T = T @ M
        return T

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        T = self.transform(q)
        R = T[..., :3, :3]
        pitch = torch.atan2(-R[..., 2, 0], torch.sqrt(R[..., 0, 0] ** 2 + R[..., 1, 0] ** 2))
        roll = torch.atan2(R[..., 2, 1], R[..., 2, 2])
        yaw = torch.atan2(R[..., 1, 0], R[..., 0, 0])
        return torch.cat([T[..., :3, 3], torch.stack([roll, pitch, yaw], dim=-1)], dim=-1)
