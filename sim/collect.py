"""Collect scripted-expert demonstrations: ``python -m sim.collect --states 1-5 --episodes 511``.

Episodes are balanced over the states. Each attempt (state, j) has its own seed, so a rerun
reproduces it; workers write attempts under ``.pending/`` and the main process moves each
finished one to ``episode_{n}.hdf5`` (successes, numbered 0..N-1 as ACT's loaders expect) or
``failed/attempt_s{state}_{j}.hdf5``. Re-running skips finished attempts; an interrupted
attempt leaves only a ``.pending`` file, removed on the next run. On resume every finished file
is verified (its arrays, the last frame of each camera, its sidecar): a corrupt one is moved to
``corrupt/`` (kept, never deleted) and its attempt is collected again, its number reused.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robot.files import read_json_object, writable_dir, write_json_atomic
from robot.parallel import add_backend_arguments
from robot.validate import (
    IMAGE_SIDE,
    MAX_TIMEOUT_S,
    check_fields,
    fraction,
    image_size,
    nonneg_int,
    positive_int,
    seconds_or_zero,
)

log = logging.getLogger(__name__)

PENDING = ".pending"
FAILED = "failed"
CORRUPT = "corrupt"


@dataclass(frozen=True)
class CollectConfig:
    """A collection run; saved as collect_config.json beside the episodes."""

    states: tuple[int, ...] = (1, 2, 3, 4, 5)
    episodes: int = 511
    out: str = "data/demos"
    workers: int = 2
    seed_base: int = 0  # attempt (state, j) uses robot.seeds.collection_seed: seed_base + 10000*state + j
    image_width: int | None = None
    image_height: int | None = None
    record_depth: bool = False
    max_attempts_factor: float = 3.0  # give a state up after this many attempts per wanted episode
    miss_probability: float = 0.0  # recovery demonstrations: share of episodes that start with a near-miss
    # Keep recording this long after the judge's verdict, which comes at the end of the whole pick cycle
    # (retention_s after the berry detaches, then the arm withdrawn clear of the plant: the record always
    # holds the pull and the whole withdrawal), as a teleoperated demonstration goes on past the moment
    # the arm is out. The judge watches the follow-through: a drop or another detachment in it makes the
    # attempt a failure.
    follow_through_s: float = 0.5
    backend: str = "process"  # where attempts run (robot.parallel): process | ray; the files are the same
    ray_address: str | None = None  # ray: "auto" or HOST:PORT; None starts a local instance for the run

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.states:
            raise ValueError("no states to collect")
        for name in ("image_width", "image_height"):
            v = getattr(self, name)
            if v is not None and not IMAGE_SIDE[0] <= v <= IMAGE_SIDE[1]:
                raise ValueError(f"CollectConfig.{name} must lie in [{IMAGE_SIDE[0]}, {IMAGE_SIDE[1]}], got {v}")
        if not self.max_attempts_factor >= 1.0:
            raise ValueError(f"max_attempts_factor must be at least 1, got {self.max_attempts_factor}")
        if self.episodes < 1:
            raise ValueError("episodes must be at least 1")
        if self.workers < 1:
            raise ValueError("workers must be at least 1")
        if not 0.0 <= self.miss_probability <= 1.0:
            raise ValueError(f"miss_probability must lie in [0, 1], got {self.miss_probability}")
        if not 0 <= self.follow_through_s <= MAX_TIMEOUT_S:
            raise ValueError(f"follow_through_s must lie in [0, {MAX_TIMEOUT_S:g}] s, got {self.follow_through_s}")
        if self.episodes > 10_000 * len(self.states):  # robot.seeds.collection_seed: attempts below 10000 per state
            raise ValueError(f"--episodes {self.episodes} cannot be collected: a state has at most 10000 attempts "
                             f"(collection seeds), at most {10_000 * len(self.states)} episodes for these states")
        from robot.seeds import check_collection_base

        check_collection_base(self.seed_base, self.states)
        self.backend_config()

    def backend_config(self) -> Any:
        """The :class:`robot.parallel.BackendConfig` the attempts run on."""
        from robot.parallel import BackendConfig

        return BackendConfig(kind=self.backend, workers=self.workers, address=self.ray_address)

    def per_state_targets(self) -> dict[int, int]:
        n, s = divmod(self.episodes, len(self.states))
        return {state: n + (1 if i < s else 0) for i, state in enumerate(self.states)}

    def seed(self, state: int, j: int) -> int:
        from robot.seeds import collection_seed

        return collection_seed(self.seed_base, state, j)


def _sim_config(cfg: CollectConfig) -> Any:
    from sim.config import SimConfig

    base = SimConfig()
    changes: dict[str, Any] = {}
    if cfg.image_width is not None:
        changes["image_width"] = cfg.image_width
    if cfg.image_height is not None:
        changes["image_height"] = cfg.image_height
    return dataclasses.replace(base, **changes)


def run_attempt(cfg: CollectConfig, state: int, j: int) -> dict[str, Any]:
    """Run the expert once in a world of its own and write the attempt under .pending; return its summary
    (:func:`record_attempt`)."""
    from sim.world import StrawberryWorld

    with StrawberryWorld(_sim_config(cfg)) as world:
        return record_attempt(world, cfg, state, j, Path(cfg.out) / PENDING / f"attempt_s{state}_{j}.hdf5")


def record_attempt(world: Any, cfg: CollectConfig, state: int, j: int, pending: Path) -> dict[str, Any]:
    """Run the expert once in ``world`` (a world of ``cfg``'s simulator, reset here to the attempt's
    seed) and write the attempt to ``pending``; return its summary.

    The attempt succeeds only if the judge's verdict is a success and nothing went wrong in the
    follow-through after it (no drop, no other berry detached): ``outcome.clean``.
    """
    from robot.episodes import write_episode
    from robot.kinematics import ScaraKinematics
    from robot.rollout import rollout
    from sim.episode import demonstration_outcome, judged_stop_rules
    from sim.expert import ExpertConfig, ScriptedExpert
    from sim.recording import EpisodeRecorder

    seed = cfg.seed(state, j)
    sim_cfg = _sim_config(cfg)
    t0 = time.perf_counter()
    world.reset(seed=seed, state=state)
    expert = ScriptedExpert(world.privileged, world.spec, seed=seed, control_hz=world.control_hz,
                            config=ExpertConfig(miss_probability=cfg.miss_probability))
    depth_cams = tuple(c for c in sim_cfg.cameras if cfg.record_depth and world.spec.camera(c).has_depth)
    rec = EpisodeRecorder(ScaraKinematics(world.spec), tuple(sim_cfg.cameras), depth_cams, world=world)
    rollout(world, expert, judged_stop_rules(world, follow_through_s=cfg.follow_through_s), [rec])
    outcome = world.outcome()
    scene = world.scene_description()
    category = demonstration_outcome(outcome)
    attrs = {"sim": True, "state": state, "seed": seed, "outcome": category, "attempt": j,
             "control_hz": sim_cfg.control_hz, "done_step": rec.verdict_step if rec.verdict_step is not None else len(rec),
             "after_verdict": "; ".join(outcome.after_verdict),
             # first step a trainer should learn from: after a deliberate near-miss, the recovery
             "train_start": int(expert.info.get("recovery_start", 0))}
    sidecar = {"state": state, "seed": seed, "attempt": j, "outcome": outcome.to_dict(),
               "sim_config": dataclasses.asdict(sim_cfg), "scene": scene,
               "expert": getattr(expert, "info", {})}
    write_episode(pending, rec.episode(attrs, sidecar))
    return {"state": state, "j": j, "success": category == "success", "outcome": category,
            "after_verdict": list(outcome.after_verdict), "steps": len(rec), "wall_s": time.perf_counter() - t0,
            "pending": str(pending)}


def verify_attempt_file(path: Path) -> tuple[int, int]:
    """(state, attempt) of a finished episode file, after checking it reads back: its arrays, the
    last frame of every camera and its sidecar. ``EpisodeError`` (a ``ValueError``) if it does not."""
    import h5py

    from robot.episodes import EpisodeError, read_episode

    ep = read_episode(path, load_images=False)  # arrays, frame counts and the sidecar's JSON
    try:
        with h5py.File(path, "r") as f:
            for ds in f["observations/images"].values():
                ds[ds.shape[0] - 1]  # the last chunk written: a truncated file fails here
    except (OSError, KeyError) as exc:
        raise EpisodeError(f"{path}: unreadable frames ({exc})") from None
    meta = ep.sidecar or {}
    try:
        return int(meta.get("state", ep.attrs["state"])), int(meta.get("attempt", ep.attrs["attempt"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise EpisodeError(f"{path}: no state/attempt recorded ({exc})") from None


def _quarantine(path: Path, out: Path, why: str) -> None:
    """Move a corrupt episode (and its sidecar) to ``out/corrupt/``: kept for inspection, never reused."""
    dest = out / CORRUPT
    dest.mkdir(parents=True, exist_ok=True)
    stem = f"{path.parent.name}_{path.stem}" if path.parent != out else path.stem
    k = 0
    while (dest / f"{stem}.{k}.hdf5").exists():
        k += 1
    log.warning("%s is corrupt (%s): moved to %s; its attempt is collected again", path, why, dest)
    side = path.with_suffix(".json")
    if side.exists():
        os.replace(side, dest / f"{stem}.{k}.json")
    os.replace(path, dest / f"{stem}.{k}.hdf5")


def _done_attempts(out: Path) -> tuple[dict[int, set[int]], dict[int, set[int]], int]:
    """(successful attempts per state, failed attempts per state, number of episodes) from the files,
    each verified (:func:`verify_attempt_file`); corrupt files are quarantined and not counted."""
    from robot.episodes import list_episodes

    ok: dict[int, set[int]] = {}
    bad: dict[int, set[int]] = {}
    n = 0
    for p in list_episodes(out) if out.exists() else []:
        try:
            state, attempt = verify_attempt_file(p)
        except ValueError as exc:
            _quarantine(p, out, str(exc))
            continue
        ok.setdefault(state, set()).add(attempt)
        n += 1
    failed_dir = out / FAILED
    if failed_dir.exists():
        for p in sorted(failed_dir.glob("attempt_*.hdf5")):
            try:
                state, attempt = verify_attempt_file(p)
            except ValueError as exc:
                _quarantine(p, out, str(exc))
                continue
            bad.setdefault(state, set()).add(attempt)
    return ok, bad, n


def _free_indices(out: Path) -> Any:
    """Episode numbers not taken in ``out``, lowest first (a quarantined episode's number is reused)."""
    from robot.episodes import list_episodes

    taken = {int(p.stem.split("_")[1]) for p in list_episodes(out)}
    i = 0
    while True:
        if i not in taken:
            yield i
        i += 1


def _move_pair(src: Path, dst: Path) -> None:
    """Move an episode and its sidecar; the HDF5 file lands last (its presence means finished)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    os.replace(src.with_suffix(".json"), dst.with_suffix(".json"))
    os.replace(src, dst)


def _clean(out: Path) -> None:
    shutil.rmtree(out / PENDING, ignore_errors=True)
    for side in list(out.glob("episode_*.json")) + list((out / FAILED).glob("attempt_*.json")):
        if not side.with_suffix(".hdf5").exists():
            side.unlink()  # orphan sidecar of an interrupted move


def collect(cfg: CollectConfig, progress: bool = True) -> dict[str, Any]:
    """Collect until every state has its share of successful episodes; return counts.

    Attempts run on ``cfg``'s back-end (:mod:`robot.parallel`), reached (or refused) before anything
    is written; workers send each attempt's files back and this process alone writes them."""
    from robot.parallel import open_session

    with open_session(cfg.backend_config()) as session:
        return _collect(cfg, session, progress)


def _collect(cfg: CollectConfig, session: Any, progress: bool) -> dict[str, Any]:
    from tqdm import tqdm

    from robot.parallel import WorkerSetup
    from sim.collect_worker import CollectWorker

    out = writable_dir(cfg.out, "collection folder")
    cfg_path = out / "collect_config.json"
    cfg_dict = dataclasses.asdict(cfg)
    if cfg_path.exists():
        old = read_json_object(cfg_path, "collection config")
        keys = ("states", "seed_base", "image_width", "image_height", "record_depth", "miss_probability",
                "follow_through_s")
        # a key missing from an older file had its default, except the follow-through (absent: none)
        defaults = {**dataclasses.asdict(CollectConfig()), "follow_through_s": 0.0}
        diff = [k for k in keys
                if old.get(k, defaults[k]) != (list(cfg_dict[k]) if isinstance(cfg_dict[k], tuple) else cfg_dict[k])]
        sim_now = json.loads(json.dumps(dataclasses.asdict(_sim_config(cfg))))
        if old.get("sim_config") != sim_now:
            diff.append("sim_config (the simulator or its judge changed)")
        if diff:
            raise ValueError(f"{out} was collected with other settings ({', '.join(diff)}); use another --out")
    write_json_atomic(cfg_path, {**cfg_dict, "sim_config": dataclasses.asdict(_sim_config(cfg))})
    _clean(out)
    ok, bad, n_episodes = _done_attempts(out)
    free = _free_indices(out)
    targets = cfg.per_state_targets()
    used = {s: set(ok.get(s, set())) | bad.get(s, set()) for s in cfg.states}  # attempts done or running
    successes = {s: len(ok.get(s, set())) for s in cfg.states}
    failures = {s: len(bad.get(s, set())) for s in cfg.states}
    in_flight = {s: 0 for s in cfg.states}
    gave_up: set[int] = set()
    bar = tqdm(total=sum(targets.values()), initial=min(sum(successes.values()), sum(targets.values())),
               desc="demos", unit="ep", disable=not progress)
    t_start = time.perf_counter()
    n_new = 0

    def _next_task() -> tuple[int, int] | None:
        for s in cfg.states:
            if s in gave_up:
                continue
            if successes[s] + in_flight[s] < targets[s]:
                if len(used[s]) >= cfg.max_attempts_factor * targets[s] + 5:
                    gave_up.add(s)
                    log.warning("state %d: giving up after %d attempts (%d successes)", s, len(used[s]), successes[s])
                    continue
                j = next(i for i in range(len(used[s]) + 1) if i not in used[s])  # lowest free attempt
                used[s].add(j)
                in_flight[s] += 1
                return s, j
        return None

    def _finish(res: dict[str, Any]) -> None:
        nonlocal n_episodes, n_new
        s = res["state"]
        in_flight[s] -= 1
        pending = Path(res["pending"])
        if res["success"]:
            _move_pair(pending, out / f"episode_{next(free)}.hdf5")
            n_episodes += 1
            successes[s] += 1
            n_new += 1
            bar.update(1)
        else:
            _move_pair(pending, out / FAILED / pending.name)
            failures[s] += 1
        bar.set_postfix_str("failed " + ",".join(f"s{k}:{v}" for k, v in failures.items()))

    with session.backend(WorkerSetup(CollectWorker, (cfg,))) as pool:
        while True:
            while pool.free_slots() and (task := _next_task()) is not None:
                pool.submit(task, task)  # attempts are planned as results land: at most one per worker waits
            if not pool.pending:
                break
            done = pool.next_done()
            state, j = done.key
            if done.ok:
                _finish(done.result.write(out / PENDING / f"attempt_s{state}_{j}.hdf5"))
            else:  # a crashed attempt (or a worker that died on it twice) counts as failed; a rerun tries it again
                log.error("attempt state %d #%d crashed: %s", state, j, done.error)
                in_flight[state] -= 1
                failures[state] += 1
    bar.close()
    shutil.rmtree(out / PENDING, ignore_errors=True)
    elapsed = time.perf_counter() - t_start
    summary = {"episodes": n_episodes, "successes": successes, "failures": failures, "targets": targets,
               "new_episodes": n_new, "elapsed_s": elapsed,
               "episodes_per_min": 60.0 * n_new / elapsed if n_new and elapsed > 0 else None,
               "incomplete_states": sorted(gave_up)}
    (out / "collect_summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> int:
    from sim.states import parse_states

    p = argparse.ArgumentParser(prog="python -m sim.collect", description=__doc__.split("\n")[0])
    p.add_argument("--states", default="1-5", help="states to collect (default 1-5: State 0 is never trained on)")
    p.add_argument("--episodes", type=positive_int, default=511,
                   help="successful episodes in total (default 511, as in the paper)")
    p.add_argument("--out", default="data/demos")
    p.add_argument("--workers", type=positive_int, default=2, help="parallel workers (processes, or Ray actors)")
    add_backend_arguments(p)
    p.add_argument("--seed-base", type=nonneg_int, default=0)
    p.add_argument("--image-size", type=image_size, default=None, help="WxH (default: the sim's)")
    p.add_argument("--depth", action="store_true", help="also record wrist-up depth")
    p.add_argument("--miss-probability", type=fraction, default=0.0,
                   help="recovery demonstrations: share of episodes whose first grasp is a deliberate near-miss "
                        "(a trainer learns only the recovery that follows; e.g. 1.0 with --out data/recovery)")
    p.add_argument("--follow-through", type=seconds_or_zero, default=CollectConfig.follow_through_s,
                   help="seconds of the expert's pull and retreat recorded after the pick succeeds (default %(default)s; "
                        "0 ends each record at the success)")
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING)
    try:
        w, h = args.image_size if args.image_size else (None, None)
        cfg = CollectConfig(states=tuple(parse_states(args.states)), episodes=args.episodes, out=args.out,
                            workers=args.workers, seed_base=args.seed_base, image_width=w, image_height=h,
                            record_depth=args.depth, miss_probability=args.miss_probability,
                            follow_through_s=args.follow_through, backend=args.backend,
                            ray_address=args.ray_address)
        summary = collect(cfg)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk (here or on a worker): one line, the finished episodes kept
        from robot.files import write_failure

        print(write_failure(exc, f"every finished episode in {args.out} is kept"), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted: every finished episode in {args.out} is kept; rerun the same command to resume",
              file=sys.stderr)
        return 130
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
