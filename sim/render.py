"""Render a state's initial scene: ``python -m sim.render --state N --seed S --out DIR``.

Writes ``wrist_up.png``, ``wrist_down.png`` (the wrist cameras at the initial pose, as a policy
sees them) and ``overview.png`` (a fixed third-person view of arm and cluster).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from robot.files import writable_dir
from robot.model import CameraSpec
from robot.seeds import seed_arg
from robot.validate import image_side
from sim import camera as cam_mod
from sim.config import SimConfig
from sim.states import STATES, state_arg
from sim.world import StrawberryWorld

OVERVIEW_CAMERA = CameraSpec("overview", xyz=(0.0, 0.0, 0.0), pitch=0.0, fov_v_deg=45.0, has_depth=False,
                             near=0.05, far=3.0, width=480, height=360)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Optical-frame pose (x right, y down, z forward) at ``eye`` looking at ``target`` with world z up."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def overview(world: StrawberryWorld, width: int = 480, height: int = 360) -> np.ndarray:
    """A third-person RGB view from behind and beside the arm, aimed at the target."""
    target = world.privileged.target().position
    tcp = world.tcp_pose()[:3, 3]
    b = math.atan2(target[1], target[0])
    c, s = math.cos(b), math.sin(b)
    off = np.array([-0.10, 0.30, 0.13])  # behind-left of the cluster, a little above, in the approach frame
    eye = target + np.array([off[0] * c - off[1] * s, off[0] * s + off[1] * c, off[2]])
    aim = 0.65 * target + 0.35 * tcp
    res = cam_mod.render(world.client, look_at(eye, aim), OVERVIEW_CAMERA,
                         width, height, world.scene.light)
    return res.rgb


def write_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write {path}")


def render_state(state: int, seed: int, out: Path, width: int = 320, height: int = 240,
                 overview_size: tuple[int, int] = (480, 360), noise: bool = True) -> list[Path]:
    if state not in STATES:
        raise ValueError(f"unknown state {state}; known: {sorted(STATES)}")
    out.mkdir(parents=True, exist_ok=True)
    cfg = SimConfig(image_width=width, image_height=height, camera_noise=noise)
    with StrawberryWorld(cfg) as world:
        obs = world.reset(seed=seed, state=state)
        paths = []
        for name, frame in obs.images.items():
            p = out / f"{name}.png"
            write_png(p, frame.rgb)
            paths.append(p)
        p = out / "overview.png"
        write_png(p, overview(world, *overview_size))
        paths.append(p)
    return paths


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.render", description=__doc__.split("\n")[0])
    ap.add_argument("--state", type=state_arg, required=True, help=f"one of {sorted(STATES)}")
    ap.add_argument("--seed", type=seed_arg, default=0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--width", type=image_side, default=320)
    ap.add_argument("--height", type=image_side, default=240)
    ap.add_argument("--no-noise", action="store_true", help="render without camera noise (smaller PNGs)")
    args = ap.parse_args(argv)
    try:
        writable_dir(args.out, "--out folder")
    except ValueError as exc:
        ap.error(str(exc))
    for p in render_state(args.state, args.seed, args.out, args.width, args.height, noise=not args.no_noise):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
