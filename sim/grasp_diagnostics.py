"""Where the tool was when a policy closed the jaws: a grasp-precision diagnostic for sim episodes.

Any picking method can be scored with it; it reads the simulator's privileged state (the
target's picking point), which no policy sees.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robot.rollout import Hook

CLOSE_BELOW_M = 0.006  # a gripper command under the stub's width counts as "closing"


class GraspDiagnostics(Hook):
    """Where the tool was when the policy closed the jaws (simulated worlds only).

    Per episode: the closest the tool centre came to the target's picking point, and its
    distance (and offset, in cm) at the first step the gripper command fell below
    :data:`CLOSE_BELOW_M`; ``closes`` counts open-to-closed transitions; ``min_grip_cmd_m`` is
    the narrowest gripper command (a policy that squeezes the stub without commanding below
    the threshold shows here). Reads the sim's privileged state, never given to the policy.
    """

    @staticmethod
    def supports(world: Any) -> bool:
        """Whether ``world`` exposes the tool pose and the privileged target (the sim does)."""
        return hasattr(world, "privileged") and hasattr(world, "tcp_pose")

    def __init__(self, world: Any) -> None:
        self.world = world
        self.min_dist = float("inf")
        self.close: dict[str, Any] | None = None
        self.closes = 0
        self.min_grip_cmd = float("inf")
        self._was_closed = False

    def on_step(self, episode: Any, obs: Any, action: np.ndarray) -> None:
        self.update(action)

    def update(self, action: np.ndarray) -> None:
        tcp = np.asarray(self.world.tcp_pose(), dtype=float)[:3, 3]
        pick = np.asarray(self.world.privileged.target().picking_point, dtype=float)
        d = tcp - pick
        dist = float(np.linalg.norm(d))
        self.min_dist = min(self.min_dist, dist)
        self.min_grip_cmd = min(self.min_grip_cmd, float(action[4]))
        closed = float(action[4]) < CLOSE_BELOW_M
        if closed and not self._was_closed:
            self.closes += 1
            if self.close is None:
                self.close = {"time_s": float(self.world.time), "dist_m": dist,
                              "offset_cm": [round(100 * v, 2) for v in d]}
        self._was_closed = closed

    def to_dict(self) -> dict[str, Any]:
        return {"min_tcp_to_pick_m": self.min_dist if np.isfinite(self.min_dist) else None,
                "first_close": self.close, "closes": self.closes,
                "min_grip_cmd_m": self.min_grip_cmd if np.isfinite(self.min_grip_cmd) else None}
