"""The hybrid picker: classical perceive-plan-pick for simple cases, EPACT for clusters.

At the first step of an episode the classical perception looks at the target in the wrist-up
RGB-D frame and scores how occluded it is (:func:`occlusion_score`): the hidden fraction of
the target, the neighbouring berries near its picking point, the leaf cover and the clutter there,
and the hidden fraction not explained by leaves (:class:`HybridConfig`). Below
the threshold the classical pipeline picks; above it (or when perception finds no target)
the learned policy does. If the classical pipeline gives up before it has touched anything
(no plan, approach blocked), the hybrid falls back to the learned policy once.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.interface import Observation
from robot.validate import check_fields

log = logging.getLogger(__name__)

# Classical give-up reasons after which the learned policy may try: the arm has not touched the plant
# (nothing moved yet, or, for target_not_visible, only collision-checked looks from further viewpoints;
# the learned policy is closed-loop and starts from wherever the arm is).
FALLBACK_REASONS = frozenset({"no_plan", "approach_blocked", "no_ik", "start_in_collision", "no_ripe_berry", "target_not_visible",
                              "target_out_of_workspace", "no_depth"})


@dataclass(frozen=True)
class HybridConfig:
    """Dispatch rule, a weighted mean of five occlusion cues in [0, 1]:

    hidden fraction of the target, neighbouring berries near its picking point (saturating at
    ``neighbour_saturation``), leaf cover around the picking point in the image, clutter:
    scene points within ``clutter_radius`` of the picking point that belong neither to the
    target's fruit nor to its own stub (crossing stems, leaves, other fruit), saturating at
    ``clutter_saturation`` points, and the bare-hidden fraction: the hidden fraction times the
    part of the picking point's window that is not foliage, high when something other than
    leaves (fruit in front) hides the target. The classical planner brushes through leaves but
    must steer round fruit, so the two kinds of hiding call for different parts.
    """

    threshold: float = 0.25
    w_hidden: float = 0.35
    w_neighbours: float = 0.2
    w_leaf: float = 0.05  # the classical planner treats foliage as soft: leaves matter little to it
    w_clutter: float = 0.4
    neighbour_radius: float = 0.04
    neighbour_saturation: float = 2.0
    clutter_radius: float = 0.025
    clutter_saturation: float = 20.0
    fallback: bool = True
    w_bare_hidden: float = 0.0  # last, and 0 by default, so rules written before it read the same

    def __post_init__(self) -> None:
        check_fields(self)
        if not (math.isfinite(self.threshold) and 0.0 <= self.threshold <= 1.0):
            raise ValueError(f"threshold must lie in [0, 1], got {self.threshold}")
        if min(self.w_hidden, self.w_neighbours, self.w_leaf, self.w_clutter, self.w_bare_hidden) < 0:
            raise ValueError("weights must be >= 0")
        if min(self.neighbour_saturation, self.clutter_saturation, self.clutter_radius, self.neighbour_radius) <= 0:
            raise ValueError("saturations, clutter_radius and neighbour_radius must be positive")


def occlusion_score(metrics: dict[str, float], config: HybridConfig = HybridConfig()) -> float:
    """Occlusion score in [0, 1] from perception's metrics (NaN metrics count as fully occluded)."""
    vis, n, leaf = (metrics.get(k, math.nan) for k in ("visible_fraction", "neighbours", "leaf_cover"))
    clutter = metrics.get("clutter_points", 0.0)
    if not all(math.isfinite(v) for v in (vis, n, leaf, clutter)):
        return 1.0
    total = config.w_hidden + config.w_neighbours + config.w_leaf + config.w_clutter + config.w_bare_hidden
    hidden, leaf = 1.0 - min(1.0, max(0.0, vis)), min(1.0, max(0.0, leaf))
    raw = (config.w_hidden * hidden
           + config.w_neighbours * min(1.0, n / config.neighbour_saturation)
           + config.w_leaf * leaf
           + config.w_clutter * min(1.0, clutter / config.clutter_saturation)
           + config.w_bare_hidden * hidden * (1.0 - leaf))
    return raw / total if total > 0 else 0.0


def clutter_points(scene: Any, radius: float) -> int:
    """Scene points near the target's picking point that are not the target's fruit or stub."""
    t = scene.target_berry
    pts = np.asarray(scene.points, dtype=float)
    if t is None or len(pts) == 0:
        return 0
    pick = np.asarray(t.picking_point, dtype=float)
    near = np.linalg.norm(pts - pick, axis=1) < radius
    on_fruit = np.linalg.norm(pts - np.asarray(t.centre), axis=1) < 1.25 * t.radius
    horizontal = np.linalg.norm((pts - pick)[:, :2], axis=1)
    on_stub = (horizontal < 0.005) & (pts[:, 2] > t.top[2] - 0.003)
    return int(np.count_nonzero(near & ~on_fruit & ~on_stub))


class HybridPolicy:
    """A :class:`robot.interface.Policy` that dispatches between two policies per episode."""

    def __init__(self, classical: Any, learned: Any, config: HybridConfig = HybridConfig()) -> None:
        self.classical = classical
        self.learned = learned
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.classical.reset()
        self.learned.reset()
        self.active: Any = None
        self.dispatch: dict[str, Any] = {}
        self._fell_back = False

    @property
    def done(self) -> bool:
        return bool(self.active is not None and getattr(self.active, "done", False))

    @property
    def info(self) -> dict[str, Any]:
        inner = dict(getattr(self.active, "info", {}) or {}) if self.active is not None else {}
        inner["dispatch"] = dict(self.dispatch)
        return inner

    @property
    def future_end_poses(self) -> np.ndarray | None:
        return getattr(self.active, "future_end_poses", None) if self.active is self.learned else None

    def decide(self, obs: Observation) -> dict[str, Any]:
        """Score the target's occlusion and choose ``classical`` or ``learned``."""
        from baselines.perceive_plan_pick.perception import occlusion_metrics

        scene = self.classical.perceive_scene(obs)
        if scene is None or scene.target_berry is None:
            return {"chosen": "learned", "score": 1.0, "reason": "classical perception found no target"}
        frame = obs.images[self.classical.config.camera]
        metrics = occlusion_metrics(scene, frame, neighbour_radius=self.config.neighbour_radius)
        metrics["clutter_points"] = float(clutter_points(scene, self.config.clutter_radius))
        score = occlusion_score(metrics, self.config)
        chosen = "learned" if score > self.config.threshold else "classical"
        return {"chosen": chosen, "score": round(score, 4), **{k: round(float(v), 4) for k, v in metrics.items()},
                "threshold": self.config.threshold,
                "reason": f"occlusion score {score:.2f} {'>' if chosen == 'learned' else '<='} {self.config.threshold}"}

    def act(self, obs: Observation) -> np.ndarray:
        if self.active is None:
            self.dispatch = self.decide(obs)
            self.active = self.learned if self.dispatch["chosen"] == "learned" else self.classical
            log.info("hybrid: %s", self.dispatch["reason"])
        action = self.active.act(obs)
        if (self.active is self.classical and self.config.fallback and not self._fell_back
                and self.classical.done and self.classical.info.get("reason") in FALLBACK_REASONS):
            self._fell_back = True
            self.dispatch["fallback"] = f"classical gave up ({self.classical.info.get('reason')}); learned takes over"
            self.dispatch["chosen"] = "classical->learned"
            self.active = self.learned
            action = self.learned.act(obs)
        return action
