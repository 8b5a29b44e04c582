"""Run trials: one episode of one method in one (state, seed), in parallel worker processes."""

from __future__ import annotations

import logging
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from harness.methods import MethodSpec, build_policy
from harness.results import ResultStore, TrialResult
from harness.trial_worker import TrialWorker
from robot.parallel import BackendConfig, Session, WorkerSetup, open_session
from robot.rollout import Hook

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class TrialTask:
    """Everything a worker needs to run one trial (picklable)."""

    method: MethodSpec
    state: int
    seed: int
    trial: int
    sim_config: dict[str, Any]
    hybrid_config: dict[str, Any] | None = None
    picture_dir: str | None = None
    video_dir: str | None = None  # write the episode as an H.264 mp4 here (harness.videos)


def _policy_info(policy: Any) -> dict[str, Any]:
    info = getattr(policy, "info", None)
    return dict(info) if isinstance(info, dict) else {}


def run_trial(task: TrialTask, cache: Any = None) -> TrialResult:
    """Run one episode; any exception becomes an ``error`` outcome instead of escaping.

    ``cache``: a worker's :class:`harness.trial_worker.TrialCache` (its world and loaded learned
    policies are reused); None builds both for this trial alone."""
    t_wall = time.perf_counter()
    try:
        return _run_trial(task, t_wall) if cache is None else _run_trial(task, t_wall, cache)
    except Exception as exc:  # noqa: BLE001 - a crashing episode is recorded, the run goes on
        log.exception("trial %s state %d seed %d crashed", task.method.name, task.state, task.seed)
        return TrialResult(method=task.method.name, state=task.state, seed=task.seed, trial=task.trial,
                           outcome="error", wall_time_s=time.perf_counter() - t_wall,
                           error=f"{type(exc).__name__}: {exc}",
                           details={"traceback": traceback.format_exc(limit=6)})


def _run_trial(task: TrialTask, t_wall: float, cache: Any = None) -> TrialResult:
    from contextlib import nullcontext

    from sim.config import SimConfig
    from sim.episode import run_judged_episode
    from sim.world import StrawberryWorld

    hybrid_config = None
    if task.hybrid_config is not None:
        from policies.hybrid import HybridConfig

        hybrid_config = HybridConfig(**task.hybrid_config)
    sim_fields = dict(task.sim_config)
    if "cameras" in sim_fields:
        sim_fields["cameras"] = tuple(sim_fields["cameras"])
    opened = StrawberryWorld(SimConfig(**sim_fields)) if cache is None else nullcontext(cache.world(task.sim_config))
    with opened as world:
        world.reset(seed=task.seed, state=task.state)  # the policy may need the world's spec and rate
        policy = (build_policy(task.method, world, seed=task.seed, hybrid_config=hybrid_config) if cache is None
                  else cache.policy(task.method, world, task.seed, hybrid_config))
        recorder = _PictureRecorder(task, policy) if task.picture_dir else None
        video = _video_recorder(task, policy, world.control_hz) if task.video_dir else None
        hooks = [h for h in (recorder, video) if h is not None]
        record, _ = run_judged_episode(world, policy, task.state, task.seed, hooks=hooks, reset=False)
    info = _policy_info(policy)
    timings = {k: float(v) for k, v in (info.get("timings") or {}).items()}
    timings["policy_per_step_ms"] = record["policy_ms_per_step"]
    timings["policy_total_s"] = record["policy_ms_per_step"] * record["steps"] / 1000.0
    details = {k: record[k] for k in ("outcome", "steps", "stop", "gave_up", "reason", "policy_reason", "grasp")}
    if recorder is not None:
        details["pictures"] = recorder.save()
    if video is not None:
        details["video"] = video.result()
    return TrialResult(method=task.method.name, state=task.state, seed=task.seed, trial=task.trial,
                       outcome=record["category"], cycle_time_s=record["cycle_time_s"],
                       wall_time_s=time.perf_counter() - t_wall, timings=timings,
                       dispatch=info.get("dispatch"), details=details)


def _video_recorder(task: TrialTask, policy: Any, fps: float) -> Any:
    """The episode's video hook, or None (with a warning) where PyAV is missing."""
    from harness.videos import VideoRecorder, video_name

    folder = Path(task.video_dir or ".")
    try:
        return VideoRecorder(folder / video_name(task.method.name, task.state, task.seed), policy, fps,
                             relative_to=folder.parent)
    except ImportError as exc:
        log.warning("no video for %s state %d seed %d: %s", task.method.name, task.state, task.seed, exc)
        return None


class _PictureRecorder(Hook):
    """Keeps a few wrist frames with the policy's predicted future end poses drawn in."""

    def __init__(self, task: TrialTask, policy: Any, every: int = 45, keep: int = 4) -> None:
        self.task, self.policy, self.every, self.keep = task, policy, every, keep
        self.frames: list[np.ndarray] = []

    def on_step(self, episode: Any, obs: Any, action: np.ndarray) -> None:
        predicted = getattr(self.policy, "future_end_poses", None)
        if predicted is None or episode.steps % self.every or len(self.frames) >= self.keep:
            return
        from harness.visualize import draw_trajectory

        cams = sorted(getattr(obs.images, "rendered", obs.images))  # what the policy read (frames are lazy)
        if not cams:
            return
        panels = [draw_trajectory(obs.images[cam], np.asarray(predicted)[:, :3]) for cam in cams]
        self.frames.append(np.concatenate(panels, axis=0))

    def save(self) -> str | None:
        if not self.frames:
            return None
        import cv2

        out = Path(self.task.picture_dir)
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"trajectory_{self.task.method.name}_state{self.task.state}_seed{self.task.seed}.png"
        strip = np.concatenate(self.frames, axis=1)
        cv2.imwrite(str(path), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
        return str(path)


def run_tasks(tasks: list[TrialTask], store: ResultStore, workers: int = 1,
              progress: bool = True, on_result: Callable[[TrialResult], None] | None = None,
              backend: BackendConfig | None = None, session: Session | None = None,
              worker: WorkerSetup | None = None) -> list[TrialResult]:
    """Run ``tasks`` (skipping finished ones), append each result to ``store`` as it lands.

    Trials run on ``session`` (an open :mod:`robot.parallel` session), else on one opened for
    ``backend`` (default: ``workers`` local processes) and closed after. Each worker is built by
    ``worker`` (default :class:`harness.trial_worker.TrialWorker`) once; results come back in
    completion order and only this process writes files. A trial whose worker died is run again
    once, then recorded as an ``error`` (retried on resume); none is recorded twice.
    """
    from tqdm import tqdm

    done = {(k.method, k.state, k.seed) for k in store.finished()}
    todo = [t for t in tasks if (t.method.name, t.state, t.seed) not in done]
    skipped = len(tasks) - len(todo)
    if skipped:
        log.info("resuming: %d of %d trials already finished", skipped, len(tasks))
    results: list[TrialResult] = []
    bar = tqdm(total=len(todo), desc="trials", disable=not progress, unit="ep")

    def _record(r: TrialResult) -> None:
        store.append(r)
        results.append(r)
        bar.update(1)
        bar.set_postfix_str(f"{r.method} s{r.state} {r.outcome}")
        if on_result:
            on_result(r)

    by_key = dict(enumerate(todo))
    owned = session is None
    session = session or open_session(backend or BackendConfig(workers=workers))
    try:
        with session.backend(worker or WorkerSetup(TrialWorker)) as pool:
            for done in pool.map_unordered(by_key.items()):
                t = by_key[done.key]
                if done.ok:
                    done.result.write_files()  # the driver alone writes: pictures, videos, then the record
                    _record(done.result.result)
                else:  # the worker died (too often) or the job could not run: an infrastructure error
                    _record(TrialResult(method=t.method.name, state=t.state, seed=t.seed, trial=t.trial,
                                        outcome="error", error="worker process died" if done.lost else done.error))
    finally:
        if owned:
            session.close()
    bar.close()
    return results
