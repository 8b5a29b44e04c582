"""What a policy needs from a back-end's cameras and clock, and whether a back-end gives it.

:func:`policy_needs` reads it off any policy (learned: cameras, training frame sizes, control
rate; classical: an RGB-D frame of its camera; hybrid: both); :func:`fit_problems` lists, in one
line each, what a back-end (the simulated world, a hardware config) lacks. The harness's
pre-flight and ``hardware.deploy`` both call it before the first step.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class CameraSetup:
    """What one camera of a back-end delivers."""

    height: int
    width: int
    depth: bool


@dataclass(frozen=True)
class Backend:
    """A back-end's cameras and control rate, and how its messages name it."""

    cameras: Mapping[str, CameraSetup]
    control_hz: float | None = None  # None: the rate is not checked
    has: str = "the world renders"  # "... needs camera(s) [...], the world renders [...]"
    runs: str = "the world runs at"
    size_hint: str = ""  # appended to a frame-size problem; may use {w} and {h} (the trained size)
    depth_hint: str = ""


@dataclass(frozen=True)
class Needs:
    """What a policy reads: cameras, the frame size each must have (none: any), depth, a rate."""

    cameras: tuple[str, ...] = ()
    frame_hw: Mapping[str, tuple[int, int]] = field(default_factory=dict)
    depth: tuple[str, ...] = ()
    control_hz: float | None = None

    def merge(self, other: Needs) -> Needs:
        cams = tuple(dict.fromkeys((*self.cameras, *other.cameras)))
        depth = tuple(dict.fromkeys((*self.depth, *other.depth)))
        return Needs(cams, {**self.frame_hw, **other.frame_hw}, depth, self.control_hz or other.control_hz)


def policy_needs(policy: Any) -> Needs:
    """The needs of a learned, classical, hybrid or any other policy (duck-typed)."""
    if hasattr(policy, "classical") and hasattr(policy, "learned"):  # the hybrid picker
        return policy_needs(policy.classical).merge(policy_needs(policy.learned))
    if callable(getattr(policy, "perceive_scene", None)) and hasattr(getattr(policy, "config", None), "camera"):
        cam = policy.config.camera  # the classical pipeline: one RGB-D frame
        return Needs(cameras=(cam,), depth=(cam,))
    cams = tuple(getattr(policy, "cameras", ()) or ())
    sizes = {} if getattr(policy, "allow_resize", False) else dict(getattr(policy, "frame_hw", None) or {})
    hz = getattr(policy, "control_hz", None)
    return Needs(cams, {c: tuple(int(v) for v in hw) for c, hw in sizes.items()},
                 tuple(getattr(policy, "depth_cameras", ()) or ()), float(hz) if hz else None)


def fit_problems(policy: Any, backend: Backend) -> list[str]:
    """What keeps ``policy`` from running on ``backend``, one line each (empty when it fits)."""
    needs = policy_needs(policy)
    have = backend.cameras
    problems = []
    missing = [c for c in needs.cameras if c not in have]
    if missing:
        problems.append(f"needs camera(s) {missing}, {backend.has} {list(have)}")
    wrong: dict[tuple[tuple[int, int], tuple[int, int]], list[str]] = {}
    for cam, hw in needs.frame_hw.items():
        if cam in have and (have[cam].height, have[cam].width) != tuple(hw):
            wrong.setdefault((tuple(hw), (have[cam].height, have[cam].width)), []).append(cam)
    for ((h, w), (H, W)), cams in wrong.items():
        problems.append(f"was trained on {w}x{h} frames, {backend.has} {W}x{H} from {', '.join(cams)}"
                        + backend.size_hint.format(w=w, h=h))
    for cam in needs.depth:
        if cam in have and not have[cam].depth:
            problems.append(f"needs an RGB-D frame from {cam} (the classical pipeline perceives in depth), "
                            f"{backend.has} {cam} without depth{backend.depth_hint}")
    if needs.control_hz and backend.control_hz and abs(needs.control_hz - float(backend.control_hz)) > 1e-6:
        problems.append(f"was trained at {needs.control_hz:g} Hz, {backend.runs} {float(backend.control_hz):g} Hz")
    return problems
