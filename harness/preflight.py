"""Pre-flight of a comparison: every method must be able to run in the run's world before episode one.

A harness-wide problem (a checkpoint trained on 64x48 frames in a 128x96 world, one trained at
another control rate, a camera the world does not render, an unreadable checkpoint) would
otherwise surface as an ``error`` in every trial of that method. :func:`check_methods` loads
each learned method's policy once, exactly as the workers will, and compares what it needs with
the world's configuration; every problem found is reported at once, and nothing runs.
"""

from __future__ import annotations

import logging
from typing import Any

from harness.methods import MethodSpec

log = logging.getLogger(__name__)


def policy_problems(policy: Any, sim: dict[str, Any]) -> list[str]:
    """What keeps ``policy`` (an :class:`~learned.epact.policy.EpactPolicy`) from running in a world
    of the simulator settings ``sim`` (``SimConfig`` fields): cameras, frame size, control rate."""
    problems = []
    cams = tuple(sim.get("cameras", ()))
    missing = [c for c in policy.cameras if c not in cams]
    if missing:
        problems.append(f"needs camera(s) {missing}, the world renders {list(cams)}")
    world_hw = (int(sim["image_height"]), int(sim["image_width"]))
    if not getattr(policy, "allow_resize", False):
        wrong = sorted({tuple(hw) for c, hw in policy.frame_hw.items() if tuple(hw) != world_hw})
        if wrong:
            (h, w), = wrong[:1]
            problems.append(f"was trained on {w}x{h} frames, the world renders {world_hw[1]}x{world_hw[0]} "
                            f"(pass --image-size {w}x{h}, or compare it in a folder of its own)")
    hz = getattr(policy, "control_hz", None)
    if hz and abs(float(hz) - float(sim["control_hz"])) > 1e-6:
        problems.append(f"was trained at {float(hz):g} Hz, the world runs at {float(sim['control_hz']):g} Hz")
    return problems


def method_problems(method: MethodSpec, sim: dict[str, Any]) -> list[str]:
    """What keeps ``method`` from running in a world of ``sim`` (empty when it can)."""
    problems = []
    if method.kind in ("classical", "hybrid"):
        from baselines.perceive_plan_pick.policy import PickConfig

        cam = PickConfig().camera
        if cam not in tuple(sim.get("cameras", ())):
            problems.append(f"the classical pipeline needs camera {cam!r}, the world renders {list(sim['cameras'])}")
    if method.kind in ("learned", "hybrid"):
        from learned.epact.policy import EpactPolicy

        try:
            policy = EpactPolicy.from_checkpoint(method.checkpoint, device="cpu")
        except (ValueError, RuntimeError, OSError) as exc:
            return [*problems, f"checkpoint {method.checkpoint} cannot be loaded ({exc})"]
        problems += policy_problems(policy, sim)
    return problems


def check_methods(methods: list[MethodSpec], sim: dict[str, Any]) -> None:
    """``ValueError`` listing every method that cannot run in a world of ``sim``; else nothing."""
    found = [f"{m.name}: {why}" for m in methods for why in method_problems(m, sim)]
    if found:
        raise ValueError("some methods cannot run in this comparison's world (nothing was run): " + "; ".join(found))
    log.info("pre-flight: %d methods fit the world", len(methods))
