"""One learned-evaluation worker (a pool process or a Ray actor): its policy loaded and its world built once.

Every episode resets the world to its own (state, seed) and the episode loop resets the policy, so
an episode's record does not depend on what the worker ran before it.
"""

from __future__ import annotations

from typing import Any


class EvalWorker:
    """Runs episodes ``(seed base, state, trial)`` of one checkpoint (a :class:`robot.parallel.Worker`)."""

    def __init__(self, policy_kwargs: dict[str, Any], sim_kwargs: dict[str, Any]) -> None:
        import torch

        from learned.epact.policy import EpactPolicy
        from sim.config import SimConfig
        from sim.world import StrawberryWorld

        torch.set_num_threads(1)
        self.policy = EpactPolicy.from_checkpoint(**policy_kwargs)
        self.world = StrawberryWorld(SimConfig(**sim_kwargs))

    def run(self, job: tuple[int, int, int]) -> dict[str, Any]:
        from learned.epact.eval import _episode_record

        seed, state, trial = job
        return _episode_record(self.world, self.policy, seed, state, trial)
