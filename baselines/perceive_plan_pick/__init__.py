"""The classical perceive-plan-pick baseline: colour detection, point cloud, picking point,
OMPL joint-space planning with IK goals, executed as a :class:`robot.interface.Policy`."""

from baselines.perceive_plan_pick.policy import REASONS, PerceivePlanPickPolicy, PickConfig

__all__ = ["REASONS", "PerceivePlanPickPolicy", "PickConfig"]
