"""EncoderTransform: slots every step, goal slots once per episode and carried, images dropped, view choice,
batched envs (SerialEnv), spec consistency. Uses a small fake push env (also reused by test_train*.py)."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from blockrl.encoders.layout import SlotLayout
from blockrl.encoders.state import StateEncoder
from blockrl.encoders.transform import EncoderTransform

F = 3  # shape, size, color


class FakePushEnv(EnvBase):
    """A fast stand-in with the observation keys of FrankaPushEnv.

    A point end effector moves by ``0.05 * action`` in xy; an object within 0.05 of it is pushed along.
    Images (``render=True``) are ``V`` tiny views whose pixels encode the positions, so image encoders see the
    state. Reward = minus the mean xy goal distance (Eq. 11); success radius 0.04.
    """

    def __init__(self, num_objects=1, num_views=3, image_size=4, render=True, seed=0, split="train", **_):
        super().__init__(batch_size=torch.Size([]))
        self.K, self.V, self.S, self.render = num_objects, num_views, image_size, render
        K, V, S = self.K, self.V, self.S
        obs = {
            "achieved_goal": Unbounded((K, 2)), "desired_goal": Unbounded((K, 2)), "object_pos": Unbounded((K, 3)),
            "object_factors": Unbounded((K, F), dtype=torch.int64), "ee_pos": Unbounded((3,)),
            "is_success": Categorical(2, (1,), dtype=torch.bool),
        }
        if render:
            obs.update({
                "pixels": Unbounded((V, S, S, 3), dtype=torch.uint8),
                "goal_pixels": Unbounded((V, S, S, 3), dtype=torch.uint8),
                "segmentation": Unbounded((V, S, S), dtype=torch.uint8),
                "cam_extrinsics": Unbounded((V, 4, 4)), "cam_intrinsics": Unbounded((V, 3, 3)),
            })
        self.observation_spec = Composite(obs)
        self.action_spec = Bounded(-1.0, 1.0, (3,))
        self.reward_spec = Unbounded((1,))
        self.done_spec = Composite(done=Categorical(2, (1,), dtype=torch.bool),
                                   terminated=Categorical(2, (1,), dtype=torch.bool),
                                   truncated=Categorical(2, (1,), dtype=torch.bool))
        self._set_seed(seed)

    def _set_seed(self, seed):
        self.rng = torch.Generator().manual_seed(int(seed) if seed is not None else 0)

    def _img(self, obj, ee):
        v = torch.arange(self.V, dtype=torch.float32)[:, None, None, None]
        base = torch.cat([obj[:, :2].flatten(), ee[:2]])
        vals = ((base[:3] if base.numel() >= 3 else torch.nn.functional.pad(base, (0, 3 - base.numel()))) + 1) * 100
        return (vals.expand(self.V, self.S, self.S, 3) + v).clamp(0, 255).to(torch.uint8)

    def _obs(self):
        K = self.K
        obj = torch.cat([self.obj, torch.full((K, 1), 0.02)], -1)
        d = torch.linalg.vector_norm(self.obj - self.goal, dim=-1)
        td = TensorDict({
            "achieved_goal": self.obj.clone(), "desired_goal": self.goal.clone(), "object_pos": obj,
            "object_factors": self.factors.clone(), "ee_pos": self.ee.clone(),
            "is_success": (d < 0.04).all().reshape(1),
        }, [])
        if self.render:
            V, S = self.V, self.S
            gobj = torch.cat([self.goal, torch.full((K, 1), 0.02)], -1)
            td.update({"pixels": self._img(obj, self.ee), "goal_pixels": self._img(gobj, torch.zeros(3)),
                       "segmentation": torch.zeros(V, S, S, dtype=torch.uint8),
                       "cam_extrinsics": torch.eye(4).expand(V, 4, 4).clone() + torch.arange(V)[:, None, None],
                       "cam_intrinsics": torch.eye(3).expand(V, 3, 3).clone()})
        return td

    def _reset(self, td):
        g = self.rng
        self.obj = torch.rand(self.K, 2, generator=g) * 0.3 - 0.15
        self.goal = torch.rand(self.K, 2, generator=g) * 0.3 - 0.15
        self.ee = torch.cat([torch.rand(2, generator=g) * 0.3 - 0.15, torch.tensor([0.03])])
        self.factors = torch.stack([torch.randint(0, n, (self.K,), generator=g) for n in (3, 2, 9)], -1)
        out = self._obs()
        out.update({k: torch.zeros(1, dtype=torch.bool) for k in ("done", "terminated", "truncated")})
        return out

    def _step(self, td):
        a = td["action"].clamp(-1, 1)
        self.ee = self.ee + torch.cat([0.05 * a[:2], torch.zeros(1)])
        near = torch.linalg.vector_norm(self.obj - self.ee[:2], dim=-1) < 0.05
        self.obj = torch.where(near[:, None], self.obj + 0.05 * a[:2], self.obj)
        out = self._obs()
        out["reward"] = -torch.linalg.vector_norm(self.obj - self.goal, dim=-1).mean().reshape(1)
        out.update({k: torch.zeros(1, dtype=torch.bool) for k in ("done", "terminated", "truncated")})
        return out


class FakeSceneModel(torch.nn.Module):
    """Image encoder stand-in: every slot = (mean pixel, mean camera id, number of views, 0...): traces its inputs."""

    def __init__(self, num_slots=4, slot_dim=6):
        super().__init__()
        self.layout = SlotLayout(num_slots, slot_dim, background=(0,), agent=(1,), objects=tuple(range(2, num_slots)))
        self.w = torch.nn.Parameter(torch.ones(1))
        self.calls = []

    def encode(self, pixels, extrinsics, intrinsics):
        assert pixels.ndim == 5 and extrinsics.shape[:2] == pixels.shape[:2] and intrinsics.shape[-2:] == (3, 3)
        self.calls.append(pixels.shape[1])
        m = pixels.float().mean((1, 2, 3, 4))  # [B]
        cam = extrinsics[:, :, 0, 3].float().mean(1)  # [B] mean camera id (fake extrinsics)
        views = torch.full_like(m, pixels.shape[1])
        s = torch.zeros(pixels.shape[0], *self.layout_shape())
        s[..., 0], s[..., 1], s[..., 2] = m[:, None], cam[:, None], views[:, None]
        return s * self.w.detach()

    def layout_shape(self):
        return self.layout.num_slots, self.layout.slot_dim


def make_env(render=True, num_objects=1, T=6, seed=0, **kw):
    return TransformedEnv(FakePushEnv(num_objects=num_objects, render=render, seed=seed, **kw), StepCounter(T))


def test_image_transform_writes_slots_drops_images_and_carries_goal():
    enc = FakeSceneModel()
    env = TransformedEnv(make_env(), EncoderTransform(enc))
    check_env_specs(env)
    td = env.rollout(6, break_when_any_done=False)
    keys = set(td.keys()) | set(td["next"].keys())
    assert not keys & {"pixels", "goal_pixels", "segmentation"}
    assert td["slots"].shape == (6, 4, 6) and td["goal_slots"].shape == (6, 4, 6)
    # goal slots are constant within the episode and equal the encoding of the goal images
    assert (td["goal_slots"] == td["goal_slots"][0]).all()
    assert (td["next", "goal_slots"] == td["goal_slots"][0]).all()
    assert torch.equal(td["slots"][1:], td["next", "slots"][:-1])
    assert "slots" in env.observation_spec.keys() and "pixels" not in env.observation_spec.keys()


def test_goal_encoded_once_per_episode():
    enc = FakeSceneModel()
    env = TransformedEnv(make_env(), EncoderTransform(enc))
    env.reset()
    n0 = len(enc.calls)
    assert n0 == 2  # current + goal
    env.rollout(5, auto_reset=False, tensordict=env.reset(), break_when_any_done=False)
    assert len(enc.calls) == n0 + 2 + 5  # the reset (2) then one current-slot encoding per step


def test_view_selection_feeds_only_chosen_views():
    enc = FakeSceneModel()
    env = TransformedEnv(make_env(), EncoderTransform(enc, views=[2]))
    td = env.reset()
    assert enc.calls[-1] == 1
    assert td["slots"][0, 1] == 2.0 and td["slots"][0, 2] == 1.0  # camera 2 only (fake extrinsics)
    with pytest.raises(ValueError, match="renders 3 views"):
        TransformedEnv(make_env(), EncoderTransform(FakeSceneModel(), views=[5])).reset()
    with pytest.raises(ValueError, match="views"):
        EncoderTransform(FakeSceneModel(), views=[])


def test_state_encoder_transform_matches_encoder_and_needs_no_images():
    enc = StateEncoder(num_objects=2)
    env = TransformedEnv(make_env(render=False, num_objects=2), EncoderTransform(enc))
    check_env_specs(env)
    td = env.rollout(4, break_when_any_done=False)
    ref = enc.encode_state(td["next", "object_pos"], td["next", "object_factors"], td["next", "ee_pos"])
    assert torch.equal(td["next", "slots"], ref)
    goal = enc.encode_goal(td["desired_goal"][0], td["object_factors"][0], td["object_pos"][0])
    assert torch.equal(td["goal_slots"][-1], goal)
    with pytest.raises(ValueError, match="image encoders"):
        EncoderTransform(enc, views=[0])


def test_image_encoder_on_state_only_env_is_a_clear_error():
    env = TransformedEnv(make_env(render=False), EncoderTransform(FakeSceneModel()))
    with pytest.raises(KeyError, match="render=True"):
        env.reset()


def test_batched_envs_keep_goals_per_env_and_re_encode_on_partial_reset():
    enc = FakeSceneModel()
    base = SerialEnv(2, [lambda: make_env(T=3, seed=0), lambda: make_env(T=5, seed=1)])
    env = TransformedEnv(base, EncoderTransform(enc))
    td = env.rollout(8, break_when_any_done=False)  # env0 resets after 3 steps, env1 after 5
    g = td["goal_slots"]
    assert g.shape[:2] == (2, 8)
    assert not torch.equal(g[0, 0], g[1, 0])  # different goals per env
    assert torch.equal(g[0, 0], g[0, 2]) and not torch.equal(g[0, 2], g[0, 3])  # env0 new goal at its reset
    assert torch.equal(g[1, 0], g[1, 4]) and torch.equal(g[1, 0], g[1, 3])  # env1 goal unchanged meanwhile
    assert not torch.equal(g[1, 4], g[1, 5])
    # goal slots equal a fresh encoding of the goal images of each env at reset
    ref = TransformedEnv(make_env(T=5, seed=1), EncoderTransform(FakeSceneModel())).reset()
    assert torch.equal(ref["goal_slots"], g[1, 0])


def test_not_an_encoder_is_rejected():
    with pytest.raises(TypeError, match="not an encoder"):
        EncoderTransform(object())


class PositionsOnly(torch.nn.Module):
    """A user's state encoder (not StateEncoder): one slot per object holding its xyz, the agent slot the EE."""

    def __init__(self, num_objects=2):
        super().__init__()
        self.layout = SlotLayout(num_objects + 2, 3, background=(0,), agent=(1,),
                                 objects=tuple(range(2, num_objects + 2)))

    def encode_state(self, object_pos, object_factors, ee_pos):
        return torch.cat([torch.zeros_like(ee_pos)[..., None, :], ee_pos[..., None, :], object_pos], -2)

    def encode_goal(self, desired_goal, object_factors, object_pos, goal_ee_pos=None):
        goal = torch.cat([desired_goal, object_pos[..., 2:]], -1)
        return torch.cat([torch.zeros_like(goal[..., :2, :]), goal], -2)


def test_any_state_kind_module_is_wrapped():
    enc = PositionsOnly()
    env = TransformedEnv(make_env(render=False, num_objects=2), EncoderTransform(enc))
    assert EncoderTransform(enc).kind == "state"
    check_env_specs(env)
    td = env.rollout(3, break_when_any_done=False)
    assert torch.equal(td["next", "slots"][:, 2:], td["next", "object_pos"])
    assert torch.equal(td["next", "slots"][:, 1], td["next", "ee_pos"])
    assert torch.equal(td["goal_slots"][0, 2:, :2], td["desired_goal"][0])
