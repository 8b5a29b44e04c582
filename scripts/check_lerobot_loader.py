"""Check an ``export-lerobot`` folder with LeRobot's own ``LeRobotDataset`` (run in LeRobot's environment).

Run it with the Python of an environment that has ``lerobot`` (not ours: LeRobot 0.4.x pins an old
torch), giving the export and the episode folder it was made from::

    /tmp/lerobot-venv/bin/python scripts/check_lerobot_loader.py EXPORT_DIR SOURCE_DIR

It loads the export through ``LeRobotDataset`` (metadata, parquet frames, video decoding), reads
every frame, and compares it with the source episodes (read with h5py): ``observation.state`` and
``action`` must equal the sources at the export's dtype, the decoded frames must lie within
compression error. It also asks for an ACT-style action chunk (``delta_timestamps``). It prints
one JSON line (versions and measured differences) and exits 1 if a check fails. It imports
nothing from this project.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import re
import sys
from pathlib import Path

import numpy as np

MAX_MEAN_ABS_ERROR = 8.0  # grey levels per frame, averaged over an episode


def _source_episodes(folder: Path) -> list[dict[str, object]]:
    """Each source episode's small arrays, and its open file for frames read on demand."""
    import h5py

    pat = re.compile(r"^episode_(\d+)\.hdf5$")
    files = sorted((int(m.group(1)), p) for p in folder.iterdir() if (m := pat.match(p.name)))
    eps = []
    for _, p in files:
        f = h5py.File(p, "r")
        obs = f["observations"]
        eps.append({"qpos": obs["qpos"][()], "gripper": obs["gripper"][()], "action": f["action"][()],
                    "images": obs["images"]})
    return eps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("export")
    ap.add_argument("source")
    ap.add_argument("--backend", default=None, help="LeRobot's video backend (default: its own choice)")
    ap.add_argument("--every", type=int, default=1, help="check every N-th frame (1: all)")
    args = ap.parse_args(argv)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/strawberry-export", root=args.export, video_backend=args.backend)
    sources = _source_episodes(Path(args.source))
    dtype = np.dtype(ds.meta.features["action"]["dtype"])
    cams = [k for k in ds.meta.camera_keys]
    failures: list[str] = []
    if ds.num_episodes != len(sources):
        failures.append(f"{ds.num_episodes} episodes, the source has {len(sources)}")
    if ds.num_frames != sum(len(s["action"]) for s in sources):
        failures.append(f"{ds.num_frames} frames, the source has {sum(len(s['action']) for s in sources)}")
    state_err = action_err = 0.0
    frame_mae: list[float] = []
    checked = range(0, len(ds), max(1, args.every))
    for i in checked:
        item = ds[i]
        e, t = int(item["episode_index"]), int(item["frame_index"])
        src = sources[e]
        state = np.append(src["qpos"][t], src["gripper"][t]).astype(dtype)
        state_err = max(state_err, float(np.abs(item["observation.state"].numpy() - state).max()))
        action_err = max(action_err, float(np.abs(item["action"].numpy() - src["action"][t].astype(dtype)).max()))
        for key in cams:
            cam = key.split("observation.images.", 1)[-1]
            got = np.round(item[key].numpy().transpose(1, 2, 0) * 255.0)
            frame_mae.append(float(np.abs(got - src["images"][cam][t].astype(np.float64)).mean()))
    if state_err or action_err:
        failures.append(f"state differs by {state_err}, action by {action_err}")
    if np.mean(frame_mae) > MAX_MEAN_ABS_ERROR:
        failures.append(f"decoded frames differ by {np.mean(frame_mae):.2f} grey levels on average")
    chunked = LeRobotDataset("local/strawberry-export", root=args.export, video_backend=args.backend,
                             delta_timestamps={"action": [k / ds.fps for k in range(10)]})
    last = chunked[len(chunked) - 1]
    if tuple(last["action"].shape) != (10, 5) or not bool(last["action_is_pad"][1:].all()):
        failures.append("the action chunk at an episode's last frame is not padded")
    versions = {p: md.version(p) for p in ("lerobot", "torch", "torchvision", "torchcodec", "datasets", "av",
                                             "pyarrow", "pandas") if _installed(p)}
    print(json.dumps({"ok": not failures, "failures": failures, "versions": versions,
                      "python": sys.version.split()[0], "video_backend": ds.video_backend,
                      "episodes": ds.num_episodes, "frames": ds.num_frames, "frames_checked": len(checked),
                      "cameras": cams,
                      "max_state_diff": state_err, "max_action_diff": action_err,
                      "frame_mean_abs_error": round(float(np.mean(frame_mae)), 3),
                      "frame_mean_abs_error_worst": round(float(np.max(frame_mae)), 3),
                      "task": ds[0]["task"]}))
    return 0 if not failures else 1


def _installed(name: str) -> bool:
    try:
        md.version(name)
    except md.PackageNotFoundError:
        return False
    return True


if __name__ == "__main__":
    sys.exit(main())
