"""HER replay: future goals from the same episode and a later step, recomputed rewards, no cross-env leaks,
sampling after wrap-around, exact state round trip (the three TorchRL 0.14.1 HERReplayBuffer bugs)."""
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from blockrl.envs.task import is_success, push_reward
from blockrl.replay.her import EpisodeAssembler, HERReplayBuffer

K, N, D = 2, 4, 5


class FakeCollector:
    """Batches ``[n_envs, steps]`` like torchrl's Collector. Env i's episodes last ``T - i % 3`` steps (ended
    early), so envs run out of phase and episodes span batches. slots[..., 0:3] = (env, episode, t)."""

    def __init__(self, n_envs, T, steps, seed=0):
        self.n, self.T, self.steps = n_envs, T, steps
        self.g = torch.Generator().manual_seed(seed)
        self.t = torch.zeros(n_envs, dtype=torch.long)
        self.len = torch.tensor([T - i % 3 for i in range(n_envs)])
        self.ep = torch.zeros(n_envs, dtype=torch.long)
        self.pos = torch.rand(n_envs, K, 2, generator=self.g)
        self.goal = torch.rand(n_envs, K, 2, generator=self.g)

    def _slots(self, t):
        s = torch.zeros(self.n, N, D)
        s[..., 0] = torch.arange(self.n)[:, None].float()
        s[..., 1] = self.ep[:, None].float()
        s[..., 2] = t[:, None].float()
        return s

    def batch(self):
        rows = []
        for _ in range(self.steps):
            new = self.pos + 0.05 * torch.randn(self.n, K, 2, generator=self.g)
            done = self.t + 1 >= self.len
            td = TensorDict({
                "slots": self._slots(self.t), "goal_slots": torch.full((self.n, N, D), -1.0),
                "achieved_goal": self.pos.clone(), "desired_goal": self.goal.clone(),
                "action": torch.rand(self.n, 3, generator=self.g) * 2 - 1,
                "next": {"slots": self._slots(self.t + 1), "achieved_goal": new.clone(),
                         "reward": push_reward(new, self.goal)[:, None],
                         "is_success": is_success(new, self.goal, 0.04)[:, None],
                         "done": done[:, None], "terminated": torch.zeros(self.n, 1, dtype=torch.bool),
                         "truncated": done[:, None]},
            }, [self.n])
            rows.append(td)
            self.pos = new
            self.t = self.t + 1
            for i in done.nonzero().flatten().tolist():  # reset env i
                self.t[i] = 0
                self.ep[i] += 1
                self.pos[i] = torch.rand(K, 2, generator=self.g)
                self.goal[i] = torch.rand(K, 2, generator=self.g)
        return torch.stack(rows, 1)


def _filled(capacity_episodes=50, T=5, n_envs=3, steps=7, batches=8, her_ratio=0.5, seed=0):
    buf = HERReplayBuffer(capacity_episodes * T, T, her_ratio=her_ratio, success_radius=0.04, seed=seed)
    col = FakeCollector(n_envs, T, steps, seed=seed)
    for _ in range(batches):
        buf.extend(col.batch())
    return buf, col


def test_episodes_never_mix_envs_or_episodes():
    buf, _ = _filled()
    n = min(buf.num_episodes, buf.max_episodes)
    assert n > 0
    data = buf.storage[torch.arange(n)]
    for e in range(n):
        L = int(buf.lengths[e])
        s = data[e, :L].get("slots")
        assert (s[..., 0] == s[0, 0, 0]).all(), "an episode mixes envs"
        assert (s[..., 1] == s[0, 0, 1]).all(), "an episode mixes episodes"
        assert torch.equal(s[:, 0, 2], torch.arange(L).float()), "steps are not consecutive from 0"
        assert bool(data[e, L - 1].get(("next", "done")))


def test_relabelled_goals_come_from_same_episode_and_a_later_step():
    buf, _ = _filled(her_ratio=0.5)
    s = buf.sample(2048)
    her = s["her"]
    assert 0.4 < her.float().mean() < 0.6
    assert (s["goal_step"] >= s["step"]).all()
    # goal slots of a relabelled row = next.slots at t' of the same (env, episode): traced by slots[..., 0:3]
    gs, cur = s["goal_slots"][her], s["slots"][her]
    assert torch.equal(gs[..., 0], cur[..., 0]) and torch.equal(gs[..., 1], cur[..., 1])
    assert (gs[:, 0, 2] >= cur[:, 0, 2] + 1).all()  # next state of a step t' >= t
    assert torch.equal(gs[:, 0, 2], s["goal_step"][her].float() + 1)
    # desired goal = the positions achieved after step t'
    stored = buf.storage[s["episode"][her], s["goal_step"][her]].get(("next", "achieved_goal"))
    assert torch.equal(s["desired_goal"][her], stored)
    # others keep their real goal and goal slots
    assert (s["goal_slots"][~her] == -1).all()
    real = buf.storage[s["episode"][~her], s["step"][~her]].get("desired_goal")
    assert torch.equal(s["desired_goal"][~her], real)
    assert torch.equal(s["next", "goal_slots"], s["goal_slots"])


def test_future_goal_at_same_step_is_a_success_and_rewards_match_recomputed_distances():
    buf, _ = _filled(her_ratio=1.0)
    s = buf.sample(4096)
    ag = s["next", "achieved_goal"].numpy()
    dg = s["desired_goal"].numpy()
    ref = -np.linalg.norm(dg - ag, axis=-1).mean(-1, keepdims=True)
    np.testing.assert_allclose(s["next", "reward"].numpy(), ref, rtol=1e-6, atol=1e-7)
    ref_success = (np.linalg.norm(dg - ag, axis=-1) < 0.04).all(-1, keepdims=True)
    np.testing.assert_array_equal(s["next", "is_success"].numpy(), ref_success)
    same = s["goal_step"] == s["step"]
    assert same.any()
    assert (s["next", "reward"][same] == 0).all() and s["next", "is_success"][same].all()


def test_no_relabelling_keeps_the_env_reward():
    buf, _ = _filled(her_ratio=0.0)
    s = buf.sample(512)
    assert not s["her"].any()
    stored = buf.storage[s["episode"], s["step"]].get(("next", "reward"))
    torch.testing.assert_close(s["next", "reward"], stored)


def test_sampling_after_wraparound_keeps_only_recent_episodes():
    T = 5
    buf, col = _filled(capacity_episodes=4, T=T, n_envs=3, steps=7, batches=10, her_ratio=0.5)
    assert buf.num_episodes > 3 * buf.max_episodes
    assert (buf.lengths > 0).all() and len(buf) == int(buf.lengths.sum()) <= 4 * T
    for _ in range(5):
        s = buf.sample(256)
        assert s.shape == (256,)
        assert (s["goal_step"] >= s["step"]).all()
    # stored episodes are the newest of each env
    data = buf.storage[torch.arange(4)]
    ids = {(int(data[e, 0]["slots"][0, 0]), int(data[e, 0]["slots"][0, 1])) for e in range(4)}
    for env, ep in ids:
        assert ep >= int(col.ep[env]) - 4


def test_partial_episodes_wait_for_their_end():
    asm = EpisodeAssembler()
    col = FakeCollector(2, T=6, steps=4)
    first = asm(col.batch())  # env0 and env1 at step 4 of episodes of 6 and 5 steps: both unfinished
    assert first == []
    second = asm(col.batch())
    assert sorted(int(ep["slots"][0, 0, 0]) for ep in second) == [0, 1]
    for ep in second:
        assert ep.shape[0] == (6 if ep["slots"][0, 0, 0] == 0 else 5)
        assert torch.equal(ep["slots"][:, 0, 2], torch.arange(ep.shape[0]).float())


def test_state_dict_round_trip_gives_identical_samples():
    buf, col = _filled(batches=4)
    state = buf.state_dict()
    a = buf.sample(64)
    other = HERReplayBuffer(buf.max_episodes * buf.T, buf.T, her_ratio=buf.her_ratio, seed=123)
    other.load_state_dict(state)
    b = other.sample(64)
    assert (a == b).all()
    batch = col.batch()  # pending partial episodes continue after a resume
    assert buf.extend(batch.clone()) == other.extend(batch.clone())
    assert (buf.sample(32) == other.sample(32)).all()


def test_encoder_goal_source_calls_goal_fn():
    T = 5

    def goal_fn(sub):
        return sub["desired_goal"].sum(-1, keepdim=True).expand(-1, K, D)[:, :1].expand(-1, N, D) * 0 + 7.0

    buf = HERReplayBuffer(20 * T, T, her_ratio=1.0, goal_source="encoder", goal_fn=goal_fn)
    buf.extend(FakeCollector(2, T, 10).batch())
    s = buf.sample(32)
    assert (s["goal_slots"] == 7.0).all()


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="her_ratio"):
        HERReplayBuffer(100, 5, her_ratio=1.5)
    with pytest.raises(ValueError, match="goal_source"):
        HERReplayBuffer(100, 5, goal_source="final")
    with pytest.raises(ValueError, match="goal_fn"):
        HERReplayBuffer(100, 5, goal_source="encoder")
    with pytest.raises(ValueError, match="capacity"):
        HERReplayBuffer(3, 5)
    with pytest.raises(RuntimeError, match="no finished episode"):
        HERReplayBuffer(100, 5).sample(4)
    with pytest.raises(KeyError, match="lacks"):
        HERReplayBuffer(100, 5).extend(TensorDict({"slots": torch.zeros(2, 3, N, D)}, [2, 3]))


def test_reward_scale_multiplies_the_recomputed_reward_only():
    T = 5
    plain = HERReplayBuffer(20 * T, T, her_ratio=0.5, seed=3)
    scaled = HERReplayBuffer(20 * T, T, her_ratio=0.5, seed=3, reward_scale=5.12)
    batch = FakeCollector(2, T, 10).batch()
    plain.extend(batch.clone())
    scaled.extend(batch.clone())
    a, b = plain.sample(64), scaled.sample(64)
    torch.testing.assert_close(b["next", "reward"], 5.12 * a["next", "reward"])
    assert torch.equal(a["next", "is_success"], b["next", "is_success"])


def test_reward_objects_averages_the_first_objects_only_and_success_counts_all():
    T = 5
    first = HERReplayBuffer(20 * T, T, her_ratio=0.5, seed=3, reward_objects=1)
    first.extend(FakeCollector(2, T, 10).batch())
    s = first.sample(256)
    ag, dg = s["next", "achieved_goal"], s["desired_goal"]
    torch.testing.assert_close(s["next", "reward"], -(dg[:, :1] - ag[:, :1]).norm(dim=-1))  # object 1's distance
    assert not torch.allclose(s["next", "reward"], push_reward(ag, dg)[:, None])
    assert torch.equal(s["next", "is_success"], is_success(ag, dg, 0.04)[:, None])
    with pytest.raises(ValueError, match="reward_objects must be >= 1"):
        HERReplayBuffer(20 * T, T, reward_objects=0)
    many = HERReplayBuffer(20 * T, T, reward_objects=K + 1)
    many.extend(FakeCollector(2, T, 10).batch())
    with pytest.raises(ValueError, match=f"reward_objects={K + 1} but the stored episodes have {K} objects"):
        many.sample(8)


def _episode(T, shift):
    """One 1-object episode of T steps whose object ends ``shift`` metres (x) from its start."""
    pos = torch.zeros(T, 1, 2)
    after = pos.clone()
    after[-1, 0, 0] = shift
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    return TensorDict({"slots": torch.zeros(T, 3, 4), "goal_slots": torch.zeros(T, 3, 4), "achieved_goal": pos,
                       "desired_goal": torch.ones(T, 1, 2), "action": torch.zeros(T, 3),
                       "next": {"slots": torch.zeros(T, 3, 4), "achieved_goal": after, "reward": -torch.ones(T, 1),
                                "is_success": torch.zeros(T, 1, dtype=torch.bool), "done": done,
                                "terminated": torch.zeros(T, 1, dtype=torch.bool), "truncated": done}}, [T])


def test_moved_fraction_draws_that_share_from_episodes_that_moved_an_object():
    T = 4
    buf = HERReplayBuffer(40 * T, T, her_ratio=0.0, moved_fraction=0.5, seed=0)
    for i in range(20):  # episodes 3 and 11 move their object 3 cm, episode 7 only 1 cm
        buf.add_episode(_episode(T, 0.03 if i in (3, 11) else 0.01 if i == 7 else 0.0))
    assert buf.moved.nonzero().flatten().tolist() == [3, 11]
    ep = buf.sample(400)["episode"]
    from_moved = torch.isin(ep, torch.tensor([3, 11])).float().mean().item()
    assert 0.5 <= from_moved <= 0.5 + 0.5 * 2 / 20 + 0.05  # the forced half plus their share of the uniform half
    # no moved episode stored: plain uniform sampling, the same stream as moved_fraction=0
    a = HERReplayBuffer(40 * T, T, her_ratio=0.0, moved_fraction=0.5, seed=1)
    b = HERReplayBuffer(40 * T, T, her_ratio=0.0, seed=1)
    for buf_ in (a, b):
        for _ in range(5):
            buf_.add_episode(_episode(T, 0.0))
    assert torch.equal(a.sample(32)["episode"], b.sample(32)["episode"])
    with pytest.raises(ValueError, match="moved_fraction"):
        HERReplayBuffer(40 * T, T, moved_fraction=1.0)


def test_moved_flags_are_restored_from_the_stored_positions():
    T = 4
    buf = HERReplayBuffer(10 * T, T, her_ratio=0.0, moved_fraction=0.25, seed=0)
    for i in range(6):
        buf.add_episode(_episode(T, 0.05 if i % 2 else 0.0))
    state = buf.state_dict()
    other = HERReplayBuffer(10 * T, T, her_ratio=0.0, moved_fraction=0.25, seed=0)
    other.load_state_dict(state)
    assert torch.equal(other.moved, buf.moved) and other.moved.sum() == 3
    assert torch.equal(other.sample(16)["episode"], buf.sample(16)["episode"])


def _goal_slots_from_positions(sub):
    """goal slots whose first K rows hold the desired positions, as encoder=state's goal_fn derives them"""
    slots = torch.zeros(sub.shape[0], N, D)
    slots[:, :K, :2] = sub["desired_goal"]
    return slots


def _independent(her_ratio, seed=0):
    T = 6
    buf = HERReplayBuffer(40 * T, T, her_ratio=her_ratio, goal_source="encoder", goal_fn=_goal_slots_from_positions,
                          her_objects="independent", seed=seed)
    col = FakeCollector(3, T, 8, seed=seed)
    for _ in range(6):
        buf.extend(col.batch())
    return buf


def test_independent_relabelling_takes_each_objects_goal_from_its_own_future_step():
    buf = _independent(her_ratio=1.0)
    s = buf.sample(512)
    steps = s["object_goal_step"]
    assert steps.shape == (512, K) and (steps >= s["step"][:, None]).all()
    assert (steps < buf.lengths[s["episode"]][:, None]).all()
    for i in range(K):  # object i's goal is where object i was after its own step t'_i
        stored = buf.storage[s["episode"], steps[:, i]].get(("next", "achieved_goal"))[:, i]
        assert torch.equal(s["desired_goal"][:, i], stored)
    assert (steps[:, 0] != steps[:, 1]).float().mean() > 0.3  # the objects' steps are drawn apart
    assert torch.equal(s["goal_step"], steps.max(-1).values)
    assert torch.equal(s["goal_slots"][:, :K, :2], s["desired_goal"])  # goal slots follow the new positions
    expected = push_reward(s["next", "achieved_goal"], s["desired_goal"])[:, None]
    assert torch.allclose(s["next", "reward"], expected)


def test_independent_relabelling_keeps_the_real_goal_of_the_objects_it_leaves():
    buf = _independent(her_ratio=0.5, seed=1)
    s = buf.sample(4000)
    kept = s["object_goal_step"] == s["step"][:, None]
    real = buf.storage[s["episode"], s["step"]].get("desired_goal")
    # an object whose goal step is t either kept the episode's goal or drew t' = t (then its goal is where it ended)
    same_step = buf.storage[s["episode"], s["step"]].get(("next", "achieved_goal"))
    ok = (s["desired_goal"] == real).all(-1) | (s["desired_goal"] == same_step).all(-1)
    assert ok[kept].all()
    relabelled = (s["desired_goal"] != real).any(-1)
    mixed = relabelled.sum(-1) == 1
    assert 0.4 < mixed.float().mean() < 0.6  # 2 * 0.5 * 0.5 of the rows relabel exactly one of the two objects
    assert torch.equal(s["her"], relabelled.any(-1) | (~kept).any(-1))


def test_joint_relabelling_takes_every_objects_goal_from_one_step():
    buf, _ = _filled(her_ratio=1.0)
    s = buf.sample(256)
    steps = s["object_goal_step"]
    assert torch.equal(steps[:, 0], steps[:, 1]) and torch.equal(s["goal_step"], steps[:, 0])


def test_independent_relabelling_needs_goals_from_positions():
    with pytest.raises(ValueError, match="her_objects='independent' needs goal_source='encoder'"):
        HERReplayBuffer(100, 5, her_objects="independent")
    with pytest.raises(ValueError, match="her_objects must be one of"):
        HERReplayBuffer(100, 5, her_objects="per_goal")


def test_relabel_objects_gives_hindsight_goals_to_the_first_objects_only():
    T = 6
    buf = HERReplayBuffer(40 * T, T, her_ratio=1.0, goal_source="encoder", goal_fn=_goal_slots_from_positions,
                          relabel_objects=1, seed=2)
    col = FakeCollector(3, T, 8, seed=2)
    for _ in range(6):
        buf.extend(col.batch())
    s = buf.sample(512)
    real = buf.storage[s["episode"], s["step"]].get("desired_goal")
    future = buf.storage[s["episode"], s["object_goal_step"][:, 0]].get(("next", "achieved_goal"))
    assert torch.equal(s["desired_goal"][:, 1:], real[:, 1:])  # object 2 keeps the episode's goal in every row
    assert torch.equal(s["desired_goal"][:, 0], future[:, 0])  # object 1's comes from its future step
    assert (s["object_goal_step"][:, 1] == s["step"]).all() and s["her"].all()
    assert torch.equal(s["goal_slots"][:, :K, :2], s["desired_goal"])
    assert torch.allclose(s["next", "reward"], push_reward(s["next", "achieved_goal"], s["desired_goal"])[:, None])
    with pytest.raises(ValueError, match="relabel_objects must be >= 1"):
        HERReplayBuffer(100, 5, goal_source="encoder", goal_fn=_goal_slots_from_positions, relabel_objects=0)
    with pytest.raises(ValueError, match="relabel_objects needs goal_source='encoder'"):
        HERReplayBuffer(100, 5, relabel_objects=1)
    many = HERReplayBuffer(40 * T, T, goal_source="encoder", goal_fn=_goal_slots_from_positions,
                           relabel_objects=K + 1)
    many.extend(FakeCollector(3, T, 8).batch())
    with pytest.raises(ValueError, match=f"relabel_objects={K + 1} but the stored episodes have {K} objects"):
        many.sample(8)


def _digest(*tensors):
    import hashlib

    h = hashlib.sha256()
    for t in tensors:
        h.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


# Recorded from blockrl/replay/her.py before the task functions moved to blockrl.envs.task and before sampling
# read the storage through public TorchRL API: per batch, a digest of the drawn indices (episode, step, each
# object's goal step, her) and one of the goals they gathered (desired_goal, goal_slots).
RECORDED_SAMPLES = {
    "joint": ["b38cc7f7ab2331f2", "f980e4eaafe541ce", "eb49ff5db82c4213", "5ba8d57cff7f4c16",
              "0a0ef3bdbb6bcbc8", "c17299517411e538"],
    "independent": ["85cd452d1c0354d9", "4eb84a09af151084", "3134fe387849f870", "f7e3838f8f1e21e8",
                    "665507fc4755f359", "9ddd88944adb702d"],
}


@pytest.mark.parametrize("mode", sorted(RECORDED_SAMPLES))
def test_seeded_sampling_reproduces_the_recorded_batches(mode):
    kw = (dict(her_ratio=0.5, moved_fraction=0.25, moved_threshold=0.2) if mode == "joint" else
          dict(her_ratio=0.5, goal_source="encoder", goal_fn=_goal_slots_from_positions, her_objects="independent"))
    T = 6
    buf = HERReplayBuffer(12 * T, T, seed=7, **kw)
    col = FakeCollector(3, T, 8, seed=5)
    for _ in range(6):  # 29 episodes into 12 rows: the storage has wrapped around
        buf.extend(col.batch())
    assert buf.num_episodes == 29
    if mode == "joint":  # half the stored episodes moved an object: moved_fraction's draw has something to pick
        assert int(buf.moved.sum()) == 6
    got = []
    for _ in range(3):
        s = buf.sample(64)
        got += [_digest(s["episode"], s["step"], s["object_goal_step"], s["her"].to(torch.uint8)),
                _digest(s["desired_goal"], s["goal_slots"])]
    assert got == RECORDED_SAMPLES[mode]


def _tensors(tree):
    if isinstance(tree, torch.Tensor):
        return [tree]
    return [t for v in tree.values() for t in _tensors(v)]


def _saved_bytes(state) -> int:
    import io

    f = io.BytesIO()
    torch.save(state, f)
    return len(f.getvalue())


def test_state_dict_holds_the_filled_episodes_only():
    T, capacity = 5, 40
    buf = HERReplayBuffer(capacity * T, T, her_ratio=0.5, seed=0)
    sizes = {}
    for i in range(capacity):
        buf.add_episode(_episode(T, 0.01 * (i % 5)))
        if buf.num_episodes == capacity // 2:
            state = buf.state_dict()
            sizes["half"] = _saved_bytes(state)
            data = _tensors(state["data"])
            # every stored tensor is a compact [n, T, ...] copy: its storage holds those n episodes, no more
            assert data and all(t.shape[:2] == (capacity // 2, T) for t in data)
            assert all(t.untyped_storage().nbytes() == t.numel() * t.element_size() for t in data)
            assert state["lengths"].shape == (capacity // 2,) and state["max_episodes"] == capacity
            half_data = sum(t.numel() * t.element_size() for t in data)
    sizes["full"] = _saved_bytes(buf.state_dict())
    # the full buffer's file is larger by the second half's episodes (a file of the whole storage would not be)
    assert sizes["full"] - sizes["half"] >= half_data > 0, sizes


def test_half_full_state_dict_round_trip_resumes_exactly():
    T, capacity = 5, 40
    buf = HERReplayBuffer(capacity * T, T, her_ratio=0.5, moved_fraction=0.25, seed=4)
    col = FakeCollector(3, T, 7, seed=4)
    for _ in range(3):
        buf.extend(col.batch())
    assert 0 < buf.num_episodes < capacity // 2 and buf.assembler.state_dict()  # some tails are pending
    state = buf.state_dict()
    other = HERReplayBuffer(capacity * T, T, her_ratio=0.5, moved_fraction=0.25, seed=99)
    other.load_state_dict(state)
    assert torch.equal(other.lengths, buf.lengths) and torch.equal(other.moved, buf.moved)
    assert (other.cursor, other.num_episodes, len(other)) == (buf.cursor, buf.num_episodes, len(buf))
    for _ in range(3):  # the same batches, and the same after more collection (pending tails continue)
        assert (buf.sample(32) == other.sample(32)).all()
        batch = col.batch()
        assert buf.extend(batch.clone()) == other.extend(batch.clone())
    again = other.state_dict()
    assert torch.equal(again["lengths"], buf.state_dict()["lengths"])


def test_replay_files_with_every_rows_length_still_load():
    """Replay files written before they held the filled part only: ``lengths`` has one entry per storage row."""
    T, capacity = 5, 20
    buf = HERReplayBuffer(capacity * T, T, her_ratio=0.5, seed=2)
    buf.extend(FakeCollector(2, T, 12, seed=2).batch())
    state = buf.state_dict()
    old = dict(state, lengths=torch.cat([state["lengths"], torch.zeros(capacity - len(state["lengths"]),
                                                                       dtype=torch.long)]))
    old.pop("max_episodes")
    other = HERReplayBuffer(capacity * T, T, her_ratio=0.5, seed=0)
    other.load_state_dict(old)
    assert (buf.sample(32) == other.sample(32)).all()
    smaller = HERReplayBuffer((capacity - 1) * T, T)
    with pytest.raises(ValueError, match=f"checkpointed replay holds {capacity} episodes, this buffer {capacity - 1}"):
        smaller.load_state_dict(state)


def test_storage_slice_is_a_view_of_the_stored_episodes():
    """Sampling gathers from ``storage[:]`` (public TorchRL API); it must stay a view, not a copy of the buffer."""
    buf, _ = _filled(batches=2)
    view = buf.storage[:]
    assert view.shape[0] == buf.stored_episodes
    view.get("action")[0, 0] = 5.0
    assert torch.equal(buf.storage[0].get("action")[0], torch.full((3,), 5.0))


def test_bytes_per_transition_counts_the_stored_keys_and_no_images():
    assert HERReplayBuffer(100, 5).bytes_per_transition() is None  # nothing stored yet
    buf, _ = _filled()
    floats = 3 * N * D + 3 * K * 2 + 3 + 1  # slots, goal and next slots; 3 goal tensors; action; reward
    bools = 4  # is_success, done, terminated, truncated
    assert buf.bytes_per_transition() == 4 * floats + bools


def test_n_step_rows_sum_the_discounted_rewards_of_their_window_and_end_at_its_last_step():
    T, n, gamma = 5, 3, 0.9
    buf = HERReplayBuffer(50 * T, T, her_ratio=0.5, success_radius=0.04, seed=0, n_step=n, gamma=gamma,
                          reward_scale=2.0)
    col = FakeCollector(3, T, 7, seed=0)
    for _ in range(8):
        buf.extend(col.batch())
    s = buf.sample(512)
    ep, t, steps = s["episode"], s["step"], s["steps_to_next_obs"].squeeze(-1)
    end = torch.minimum(t + n, buf.lengths[ep]) - 1
    assert torch.equal(steps, end - t + 1) and (steps >= 1).all() and (steps < n).any() and (steps == n).any()
    assert torch.equal(s["next", "slots"][..., 0, 2], (end + 1).float())  # slots[..., 2] holds the step: end's next
    stored = buf.storage[:]
    for i in range(0, 512, 37):
        ach = stored["next", "achieved_goal"][ep[i], t[i]:end[i] + 1]
        r = -(ach - s["desired_goal"][i]).norm(dim=-1).mean(-1)
        want = 2.0 * sum(gamma ** j * r[j] for j in range(len(r)))
        assert s["next", "reward"][i].item() == pytest.approx(want.item(), rel=1e-5, abs=1e-6)
        assert torch.equal(s["next", "achieved_goal"][i], stored["next", "achieved_goal"][ep[i], end[i]])
    with pytest.raises(ValueError, match="n_step must be >= 1"):
        HERReplayBuffer(100, 5, n_step=0)
