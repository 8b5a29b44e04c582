"""The policy that holds: it commands the observed joints and gripper (dry runs)."""

from __future__ import annotations

import numpy as np

from robot.interface import Observation, make_action


class HoldPolicy:
    """Commands the observed joints and gripper: the arm stays where it is (dry runs)."""

    def reset(self) -> None:
        pass

    def act(self, obs: Observation) -> np.ndarray:
        return make_action(obs.qpos, obs.gripper)
