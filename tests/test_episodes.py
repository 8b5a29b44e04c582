"""Episode files: write/read round trip, atomic writes, clear errors on malformed files."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from robot.episodes import Episode, EpisodeError, episode_path, list_episodes, read_episode, write_episode


def _episode(T: int = 5) -> Episode:
    rng = np.random.default_rng(0)
    return Episode(
        qpos=rng.normal(size=(T, 4)), qvel=rng.normal(size=(T, 4)), action=rng.normal(size=(T, 5)),
        end_pose=rng.normal(size=(T, 6)), gripper=rng.uniform(0, 0.04, T),
        images={"wrist_up": rng.integers(0, 255, (T, 6, 8, 3), dtype=np.uint8),
                "wrist_down": rng.integers(0, 255, (T, 6, 8, 3), dtype=np.uint8)},
        depth={"wrist_up": rng.uniform(0.05, 1.0, (T, 6, 8)).astype(np.float32)},
        attrs={"sim": True, "state": 2, "seed": 7, "outcome": "success"},
        sidecar={"scene": {"berries": [1, 2]}, "seed": 7})


def test_round_trip(tmp_path):
    ep = _episode()
    path = write_episode(episode_path(tmp_path, 3), ep)
    back = read_episode(path)
    for key in ("qpos", "qvel", "action", "end_pose", "gripper"):
        np.testing.assert_array_equal(getattr(back, key), getattr(ep, key))
    for cam in ep.images:
        np.testing.assert_array_equal(back.images[cam], ep.images[cam])
    np.testing.assert_allclose(back.depth["wrist_up"], ep.depth["wrist_up"], atol=6e-4)
    assert back.attrs["state"] == 2 and back.attrs["outcome"] == "success" and back.attrs["sim"]
    assert back.sidecar == ep.sidecar
    assert list_episodes(tmp_path) == [path]
    light = read_episode(path, load_images=False)
    assert light.length == 5 and light.images["wrist_up"].shape[0] == 5
    with h5py.File(path) as f:  # the layout ACT's loaders expect
        assert f["/observations/images/wrist_up"].shape == (5, 6, 8, 3)
        assert f["/action"].shape == (5, 5) and f.attrs["sim"]


def test_write_rejects_bad_shapes(tmp_path):
    ep = _episode()
    ep.action = ep.action[:, :4]
    with pytest.raises(EpisodeError, match="action"):
        write_episode(episode_path(tmp_path, 0), ep)
    assert list(tmp_path.iterdir()) == []


def test_reader_names_file_on_corruption(tmp_path):
    good = write_episode(episode_path(tmp_path, 0), _episode())
    truncated = episode_path(tmp_path, 1)
    truncated.write_bytes(good.read_bytes()[:500])
    with pytest.raises(EpisodeError, match="episode_1.hdf5"):
        read_episode(truncated)
    missing = episode_path(tmp_path, 2)
    with h5py.File(missing, "w") as f:
        f.create_dataset("action", data=np.zeros((3, 5)))
    with pytest.raises(EpisodeError, match="episode_2.hdf5.*missing key"):
        read_episode(missing)
    mismatch = episode_path(tmp_path, 3)
    write_episode(mismatch, _episode())
    with h5py.File(mismatch, "a") as f:
        del f["action"]
        f.create_dataset("action", data=np.zeros((4, 5)))
    with pytest.raises(EpisodeError, match="episode_3.hdf5.*action"):
        read_episode(mismatch)
    assert read_episode(good).length == 5  # the good episode still loads
