"""Pre-flight of a comparison: every method must be able to run in the run's world before episode one.

A harness-wide problem (a checkpoint trained on 64x48 frames in a 128x96 world, one trained at
another control rate, a camera the world does not render, an ONNX export of another camera set
or frame size, an unreadable checkpoint) would otherwise surface as an ``error`` in every trial of
that method. :func:`check_methods` builds each method's policy once through the same factory the
workers use (:func:`harness.methods.method_policy`) and compares what it needs with the world's
configuration (:func:`policies.fit.fit_problems`); every problem found is reported at once, and
nothing runs.
"""

from __future__ import annotations

import logging
from typing import Any

from harness.methods import MethodSpec, method_policy
from policies.fit import Backend, CameraSetup, fit_problems

log = logging.getLogger(__name__)


def sim_backend(sim: dict[str, Any]) -> Backend:
    """The cameras and rate of a world of the simulator settings ``sim`` (``SimConfig`` fields)."""
    from robot.model import DEFAULT_SPEC

    hw = (int(sim["image_height"]), int(sim["image_width"]))
    cams = {c: CameraSetup(*hw, depth=DEFAULT_SPEC.camera(c).has_depth) for c in sim.get("cameras", ())}
    return Backend(cams, float(sim["control_hz"]), size_hint=" (pass --image-size {w}x{h}, or compare it in a "
                                                               "folder of its own)")


def policy_problems(policy: Any, sim: dict[str, Any]) -> list[str]:
    """What keeps ``policy`` from running in a world of the simulator settings ``sim``: cameras,
    frame size, depth, control rate."""
    return fit_problems(policy, sim_backend(sim))


def method_problems(method: MethodSpec, sim: dict[str, Any]) -> list[str]:
    """What keeps ``method`` from running in a world of ``sim`` (empty when it can)."""
    if method.kind == "scripted":
        return []  # privileged: it reads no camera
    try:
        policy = method_policy(method, control_hz=float(sim["control_hz"]), device="cpu")
    except (ValueError, RuntimeError, OSError) as exc:
        what = f"checkpoint {method.checkpoint}" if method.checkpoint else "its policy"
        return [f"{what} cannot be loaded ({exc})"]
    return policy_problems(policy, sim)


def check_methods(methods: list[MethodSpec], sim: dict[str, Any]) -> None:
    """``ValueError`` listing every method that cannot run in a world of ``sim``; else nothing."""
    found = [f"{m.name}: {why}" for m in methods for why in method_problems(m, sim)]
    if found:
        raise ValueError("some methods cannot run in this comparison's world (nothing was run): " + "; ".join(found))
    log.info("pre-flight: %d methods fit the world", len(methods))
