"""Episode videos of the comparison: the H.264 hook, the runner's video per trial, the report's links."""

from __future__ import annotations

import json

import numpy as np
import pytest

av = pytest.importorskip("av")

from harness.videos import VideoRecorder, video_name
from robot.rollout import MaxSteps, rollout

SIZE = (32, 24)


def _probe(path):
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        frames = sum(1 for _ in c.decode(s))
        return s.codec_context.name, s.pix_fmt, s.width, s.height, frames


class _Predicting:
    """Holds still and 'predicts' a short path ahead of the tool, as EPACT-EE exposes it."""

    def __init__(self, robot) -> None:
        self.robot = robot
        self.future_end_poses = None

    def reset(self) -> None:
        pass

    def act(self, obs):
        tcp = self.robot.kin.fk(obs.qpos, check_limits=False)
        self.future_end_poses = np.array([tcp + np.array([0.01 * k, 0, -0.005 * k, 0, 0, 0]) for k in range(8)])
        return np.append(obs.qpos, 0.02)


def test_video_hook_writes_h264_of_both_views(tmp_path):
    from robot.fake import KinematicRobot

    with KinematicRobot(image_size=SIZE) as robot:
        robot.reset(seed=0)
        policy = _Predicting(robot)
        hook = VideoRecorder(tmp_path / "videos" / "ep.mp4", policy, robot.control_hz, relative_to=tmp_path)
        episode = rollout(robot, policy, [MaxSteps(12)], [hook])
    assert hook.result() == "videos/ep.mp4"
    codec, pix_fmt, w, h, frames = _probe(tmp_path / "videos" / "ep.mp4")
    assert (codec, pix_fmt) == ("h264", "yuv420p")  # what browsers play (mp4v does not)
    assert (w, h) == (2 * 2 * SIZE[0], 2 * SIZE[1]) and frames == episode.steps == 12


def test_video_name_is_safe_for_links():
    assert video_name("epact-ee@wrist_up", 3, 300001) == "epact-ee@wrist_up_state3_seed300001.mp4"
    assert "/" not in video_name("a/b c", 0, 1)


def test_runner_saves_one_video_per_trial(tmp_path):
    from harness.methods import MethodSpec
    from harness.trial import TrialTask, run_trial

    task = TrialTask(MethodSpec("scripted", "scripted"), 0, 1, 0,
                     {"image_width": SIZE[0], "image_height": SIZE[1], "timeout_s": 8.0},
                     video_dir=str(tmp_path / "videos"))
    result = run_trial(task)
    assert result.error is None, result.error
    assert result.details["video"] == "videos/scripted_state0_seed1.mp4"
    codec, _, _, _, frames = _probe(tmp_path / result.details["video"])
    assert codec == "h264" and frames == result.details["steps"]


def test_report_links_the_videos(tmp_path):
    from harness.report import write_reports
    from harness.results import TrialResult

    results = [TrialResult(method="scripted", state=0, seed=s, trial=s, outcome="success",
                           details={"video": f"videos/scripted_state0_seed{s}.mp4"}) for s in (1, 2)]
    results.append(TrialResult(method="classical", state=0, seed=1, trial=0, outcome="trajectory_error"))
    paths = write_reports(results, {}, tmp_path)
    report = paths["report"].read_text()
    assert "## Episode videos" in report
    assert "[seed 1: success](videos/scripted_state0_seed1.mp4)" in report
    assert "| classical |" not in report.split("## Episode videos")[1]  # no video, no row
    summary = json.loads(paths["summary"].read_text())
    assert [v["seed"] for v in summary["videos"]["scripted"]["0"]] == [1, 2]


def test_compare_cli_videos_end_to_end_and_resume(tmp_path):
    from harness.cli import main

    out = tmp_path / "cmp"
    args = ["--states", "0", "--methods", "scripted", "--trials", "1", "--workers", "1", "--image-size", "32x24",
            "--timeout", "8", "--out", str(out)]
    assert main([*args, "--videos"]) == 0
    report = (out / "report.md").read_text()
    assert "## Episode videos" in report and "(videos/scripted_state0_seed" in report
    assert json.loads((out / "config.json").read_text())["fixed"]["videos"] is True
    assert len(list((out / "videos").glob("*.mp4"))) == 1
    assert main(args) == 2  # a folder made with videos refuses a run without them
    assert main([*args, "--videos"]) == 0  # and resumes with them
