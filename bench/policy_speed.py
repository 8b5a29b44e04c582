"""Parameter counts and per-step inference latency of every ACT/EPACT variant x camera set (Table III).

    python bench/policy_speed.py                      # both presets, CPU (and CUDA when present)
    python bench/policy_speed.py --presets cpu --train  # also training throughput at the preset's batch
    python bench/policy_speed.py --presets cpu --variants epact-ee --cameras both --train \
        --set backbone=resnet18-l2 --set image_hw=[64,86]   # a variant of the preset
    python bench/policy_speed.py --presets cpu --variants epact-ee --cameras both --train --precision bf16

Latency is one ``EpactPolicy.act`` call (preprocessing, network query, temporal ensembling)
on observations at the frames the preset expects (sim 96x128 for ``cpu``, 480x640 for
``paper``), batch 1, after warm-up; median and 95th percentile over ``--reps`` calls (the
paper preset runs fewer repetitions on a CPU: it is slow there). Weights are random: speed
and size do not depend on them.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learned.epact.config import PRECISIONS, VARIANTS, preset
from learned.epact.model import EpactModel, count_parameters
from learned.epact.policy import EpactPolicy
from learned.epact.train import autocast, parse_set_items, resolve_precision
from robot.interface import CameraFrame, Observation
from robot.validate import positive_int

CAMERA_SETS = {"up": ("wrist_up",), "down": ("wrist_down",), "both": ("wrist_up", "wrist_down")}
FRAME_HW = {"paper": (480, 640), "cpu": (96, 128), "tiny": (32, 40)}


def _model(preset_name: str, variant: str, cams: tuple[str, ...], overrides: dict | None = None) -> EpactModel:
    torch.manual_seed(0)
    m = EpactModel(preset(preset_name, variant, cams, **(overrides or {})).model)
    m.normalizer.fit({k: {"mean": np.zeros(n), "std": np.ones(n)} for k, n in (("qpos", 4), ("action", 5),
                                                                             ("end_pose", 6))})
    return m


def _obs(cams: tuple[str, ...], hw: tuple[int, int], rng: np.random.Generator) -> Observation:
    K = np.array([[hw[0], 0, hw[1] / 2], [0, hw[0], hw[0] / 2], [0, 0, 1.0]])
    frames = {c: CameraFrame(rgb=rng.integers(0, 255, (*hw, 3), dtype=np.uint8), K=K, pose=np.eye(4)) for c in cams}
    return Observation(qpos=np.array([-0.9, 1.8, 0.15, -0.9]), gripper=0.04, time=0.0, images=frames)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def latency(policy: EpactPolicy, obs: Observation, reps: int, warmup: int) -> tuple[float, float]:
    """Median and p95 milliseconds per ``act`` call."""
    for _ in range(warmup):
        policy.act(obs)
    times = []
    for _ in range(reps):
        _sync(policy.device)
        t = time.perf_counter()
        policy.act(obs)
        _sync(policy.device)
        times.append(1000 * (time.perf_counter() - t))
    return float(np.median(times)), float(np.percentile(times, 95))


def train_throughput(model: EpactModel, batch_size: int, device: torch.device, reps: int,
                     precision: str = "fp32") -> float:
    """Training samples per second (forward, backward, AdamW step) on random data."""
    c = model.config
    model.to(device).train()
    opt = torch.optim.AdamW(model.parameters(), 1e-4)
    B = batch_size
    b = {"qpos": torch.randn(B, 4), "images": torch.rand(B, len(c.cameras), 3, *c.image_hw),
         "action": torch.randn(B, c.chunk, 5), "end_pose": torch.randn(B, c.chunk, 6),
         "is_pad": torch.zeros(B, c.chunk, dtype=torch.bool)}
    b = {k: v.to(device) for k, v in b.items()}
    times = []
    for i in range(reps + 1):
        _sync(device)
        t = time.perf_counter()
        with autocast(device, precision):
            loss = model.loss(b)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        _sync(device)
        if i:
            times.append(time.perf_counter() - t)
    return B / float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default="paper,cpu")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--cameras", default="up,down,both")
    ap.add_argument("--devices", default="auto", help="auto (cpu, plus cuda when present), cpu, cuda")
    ap.add_argument("--reps", type=positive_int, default=30, help="timed calls per configuration (cpu preset)")
    ap.add_argument("--paper-reps-cpu", type=positive_int, default=3, help="timed calls for the paper preset on a CPU")
    ap.add_argument("--threads", type=positive_int, help="torch CPU threads (default: torch's)")
    ap.add_argument("--train", action="store_true", help="also measure training samples/s at the preset's batch")
    ap.add_argument("--precision", default="fp32", choices=PRECISIONS,
                    help="training forward pass precision for --train (bf16: autocast)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a model field of the presets (JSON value), e.g. --set backbone=resnet18-l2")
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args(argv)
    try:
        overrides = parse_set_items(args.set)
    except ValueError as exc:
        ap.error(str(exc))
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else []) if args.devices == "auto" else \
        args.devices.split(",")
    rng = np.random.default_rng(0)
    rows = []
    header = "| preset | policy | cameras | device | params | latency median (ms) | p95 (ms) |" + \
        (" train samples/s |" if args.train else "")
    print(f"# machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, "
          f"torch {torch.__version__}" + (f", GPU {torch.cuda.get_device_name()}" if torch.cuda.is_available() else ""))
    print(header)
    print("|" + "|".join("---" for _ in range(header.count("|") - 1)) + "|")
    for pname in args.presets.split(","):
        for variant in args.variants.split(","):
            for cname in args.cameras.split(","):
                cams = CAMERA_SETS[cname]
                model = _model(pname, variant, cams, overrides)
                n = count_parameters(model)
                obs = _obs(cams, FRAME_HW[pname], rng)
                for dev in devices:
                    device = torch.device(dev)
                    hw = FRAME_HW[pname]
                    policy = EpactPolicy(model, {c: hw for c in cams}, device=device)
                    slow = pname == "paper" and dev == "cpu"
                    med, p95 = latency(policy, obs, args.paper_reps_cpu if slow else args.reps, 1 if slow else 3)
                    row = {"preset": pname, "variant": variant, "cameras": cname, "device": dev, "params": n,
                           "latency_ms_median": med, "latency_ms_p95": p95}
                    line = f"| {pname} | {variant} | {cname} | {dev} | {n / 1e6:.2f}M | {med:.1f} | {p95:.1f} |"
                    if args.train:
                        bs = preset(pname, variant, cams).train.batch_size
                        sps = train_throughput(model, bs, device, 2 if slow else 5,
                                               resolve_precision(args.precision, device))
                        row["train_samples_per_s"] = sps
                        line += f" {sps:.1f} (batch {bs}) |"
                        model.eval()
                    rows.append(row)
                    print(line, flush=True)
                del model
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
