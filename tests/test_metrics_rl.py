"""Tests of the RL metrics (paper Eq. 11-16) and the mean +- std over seeds."""
import numpy as np
import pytest
import torch

from blockrl.metrics import rl


def test_distances_reward_and_success():
    desired = np.zeros((2, 2, 2))
    achieved = np.array([[[0.03, 0.0], [0.0, 0.04]], [[0.0, 0.01], [0.3, 0.4]]])
    dist = rl.object_distances(achieved, desired)
    assert np.allclose(dist, [[0.03, 0.04], [0.01, 0.5]])
    assert np.allclose(rl.reward(achieved, desired), [-0.035, -0.255])
    # strict < R: 0.04 is not within 0.04
    assert np.array_equal(rl.success(achieved, desired, 0.04), [0.0, 0.0])
    assert np.array_equal(rl.success(achieved, desired, 0.05), [1.0, 0.0])
    assert np.allclose(rl.success_fraction(achieved, desired, 0.04), [0.5, 0.5])
    assert np.allclose(rl.max_object_distance(achieved, desired), [0.04, 0.5])
    assert np.allclose(rl.average_object_distance(achieved, desired), [0.035, 0.255])


def test_object_progress_counts_moved_and_closer_objects_per_slot():
    goal = np.array([[[0.2, 0.0], [0.0, 0.2]], [[0.2, 0.0], [0.0, 0.2]]])
    start = np.zeros((2, 2, 2))
    # episode 0: object 1 pushed 5 cm towards its goal, object 2 untouched;
    # episode 1: object 1 pushed 3 cm away from its goal, object 2 moved 1 cm (below the 2 cm threshold)
    final = np.array([[[0.05, 0.0], [0.0, 0.0]], [[-0.03, 0.0], [0.0, 0.01]]])
    p = rl.object_progress(start, final, goal)
    assert p == pytest.approx({"moved_objects": 0.5, "closer_objects": 0.25, "closer_object_1": 0.5,
                               "closer_object_2": 0.0})
    one = rl.object_progress(start[:, :1], final[:, :1], goal[:, :1])
    assert one == pytest.approx({"moved_objects": 1.0, "closer_objects": 0.5})  # no per-slot keys for one object
    assert rl.object_progress(torch.zeros(1, 1, 3), torch.zeros(1, 1, 3), torch.ones(1, 1, 3))["moved_objects"] == 0.0
    with pytest.raises(ValueError, match=r"\[E, K, 2\]"):
        rl.object_progress(start, final[:1], goal)


def test_z_is_ignored_and_torch_inputs():
    a = torch.tensor([[[0.0, 0.0, 1.0]]])
    d = torch.tensor([[[0.0, 0.0, 0.0]]])
    assert rl.object_distances(a, d)[0, 0] == 0.0


def test_average_return_and_episode_metrics():
    rewards = np.array([[-1.0, -0.5, 0.0], [-0.2, -0.2, -0.2]])
    assert np.allclose(rl.average_return(rewards), [-0.5, -0.2])
    assert np.allclose(rl.average_return([np.array([-1.0, 0.0]), np.array([-0.3])]), [-0.5, -0.3])
    achieved = np.array([[[0.0, 0.0]], [[0.1, 0.0]]])
    desired = np.zeros_like(achieved)
    m = rl.episode_metrics(achieved, desired, rewards, radius=0.04)
    assert set(m) == set(rl.METRIC_NAMES)
    assert m["success_rate"] == 0.5 and m["success_fraction"] == 0.5
    assert m["avg_return"] == pytest.approx(-0.35)
    assert m["max_obj_dist"] == pytest.approx(0.05) and m["avg_obj_dist"] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="same E episodes"):
        rl.episode_metrics(achieved, desired, rewards[:1], radius=0.04)
    with pytest.raises(ValueError, match=r"\[E, T\]"):
        rl.average_return(np.zeros(3))
    with pytest.raises(ValueError, match=r"\[..., K, 2\]"):
        rl.object_distances(np.zeros((2, 2)), np.zeros((2, 3)))


def test_mean_std_over_seeds():
    seeds = [{"success_rate": 0.9, "avg_return": -0.2}, {"success_rate": 1.0, "avg_return": -0.1}, {"success_rate": 0.8}]
    s = rl.mean_std_over_seeds(seeds)
    assert s["success_rate"]["mean"] == pytest.approx(0.9)
    assert s["success_rate"]["std"] == pytest.approx(np.std([0.9, 1.0, 0.8]))
    assert rl.mean_std_over_seeds(seeds, ddof=1)["success_rate"]["std"] == pytest.approx(0.1)
    assert s["avg_return"]["n"] == 2
    assert rl.format_mean_std(s["success_rate"]) == "0.900 \u00b1 0.082"
    with pytest.raises(ValueError):
        rl.mean_std_over_seeds([])
