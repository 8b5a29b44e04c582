"""scripts/gpu_check.sh, the prepared GPU measurement: its refusals here; its whole run is `-m slow`."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "gpu_check.sh"


def _run(args: list[str], **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=900, check=False,
                          env={**os.environ, "PYTHON": sys.executable, **env})


def test_gpu_check_needs_a_verb_and_refuses_a_run_without_its_demonstrations(tmp_path):
    assert _run([]).returncode == 2
    done = _run(["run"], GPU_CHECK_DATA=str(tmp_path / "absent"), OUT=str(tmp_path / "out"))
    assert done.returncode == 2 and "prepare" in done.stderr


@pytest.mark.slow
def test_gpu_check_runs_end_to_end_on_the_cpu_without_the_simulator(tmp_path):
    """What the GPU machine lacks (simulator, Pinocchio, Open3D, OMPL) is made unimportable for `run`."""
    data, out, block = tmp_path / "demos", tmp_path / "out", tmp_path / "block"
    assert _run(["prepare"], GPU_CHECK_DATA=str(data)).returncode == 0
    block.mkdir()
    for name in ("pybullet", "pinocchio", "open3d", "ompl", "ray"):
        (block / f"{name}.py").write_text("raise ImportError('not on the GPU machine')\n")
    done = _run(["run"], GPU_CHECK_DATA=str(data), OUT=str(out), GPU_CHECK_DEVICE="cpu", GPU_CHECK_PRESETS="tiny",
                GPU_CHECK_STEPS="3", PYTHONPATH=str(block))
    assert done.returncode == 0, done.stderr[-2000:]
    names = {p.name for p in out.iterdir()}
    assert names == {"machine.txt", "policy_speed.txt", "policy_speed.json", "train.log", "train_losses.csv",
                     "train_config.json"}
    assert len((out / "train_losses.csv").read_text().splitlines()) >= 2
