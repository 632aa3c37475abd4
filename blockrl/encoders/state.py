"""``encoder=state``: an oracle "scene model" that builds block slots from ground truth (no vision).

It honours the same :class:`SlotLayout` contract as the learned encoders, so every policy (BT included) runs on
it, fast and with env ``render=False``. Slot order: ``[background, agent, object_1..object_K]``.

- Object slot: ``F + 1`` blocks of equal width ``block_dim``: ``[position | factor_1 one-hot | ... ]`` with
  factors in ``object_factors`` column order (shape, size, color for franka). Position is
  ``(pos - position_center) * position_scale`` (xyz, or xy when ``position_dims=2``), zero-padded to
  ``block_dim``. ``layout.position_blocks = (0,)``.
- Agent slot: the end-effector position in the position block, other blocks zero.
- Background slot: constant zeros (policies drop it).
- ``identity`` says what the non-position blocks hold (the layout is the same in every mode):
  ``"factors"``, the one-hot attributes above; ``"index"``, a one-hot of the object's index in the first of them
  (zeros elsewhere), so that object i and goal object i carry the same constant tag; ``"none"``, zeros. Goal
  slots list the objects in the same order as the state slots, so ``index`` tells every policy (and BT's
  matching) which goal belongs to which object without the attributes. Why it exists: measured on 1-object push
  (``policy=mlp``), one-hot attributes that change from episode to episode kept the actor away from the object
  (episodes that moved it: 0-25%, eval distance 0.21 m through 30k frames), while position-only slots learned to
  push (91% of episodes by 20k frames, eval distance 0.11 m at 20k); what RL needs from an oracle is where things
  are and which goal is whose.

Goal slots (``encode_goal``): objects at ``desired_goal`` xy with their current height (objects rest on the
table, so the height at the goal equals the height now; without ``object_pos`` it is ``table_height`` plus the
size's half extent), the same factors, and the agent at ``goal_ee_pos``. The goal agent is the end effector *of
the goal render*: ``FrankaPushEnv`` renders goal images with the robot parked (``TabletopScene.park_robot``), so
that EE position is the same constant in every episode, about ``(-0.22, 0, 0.48)``, the default here. Image
encoders see that parked robot in ``goal_pixels``; the state encoder mirrors it. Pass ``goal_ee_pos=`` per
call (or a ``goal_ee_pos`` env key through ``encode_tensordict``) for an env whose goal scenes place the robot.

``visible_objects=N`` (default: all) zeroes the slots of every object after the first N, in the state and the
goal: the policy does not see them although they are in the scene and in the reward. An ablation for measuring
what a distractor's mere presence in the input costs a policy (2-object push with one object hidden).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from blockrl.encoders.layout import SlotLayout
from blockrl.envs.attributes import COLOR_NAMES, SHAPES, SIZE_HALF_EXTENT, SIZES

IDENTITIES = ("factors", "index", "none")
DEFAULT_FACTOR_SIZES: tuple[int, ...] = (len(SHAPES), len(SIZES), len(COLOR_NAMES))
# EE of the parked robot (PARK_QPOS) in FrankaPushEnv's goal renders, measured with TabletopScene.ee_pos().
PARKED_EE_POS: tuple[float, float, float] = (-0.2228, 0.0, 0.4837)


class StateEncoder(nn.Module):
    """Ground-truth slots ``[*, K + 2, (F + 1) * block_dim]`` with a block layout (position block 0)."""

    def __init__(
        self,
        num_objects: int,
        factor_sizes: Sequence[int] = DEFAULT_FACTOR_SIZES,
        position_dims: int = 3,
        position_scale: float = 4.0,
        position_center: Sequence[float] = (0.0, 0.0, 0.0),
        block_dim: int | None = None,
        goal_ee_pos: Sequence[float] = PARKED_EE_POS,
        table_height: float = 0.0,
        size_half_extents: Sequence[float] = tuple(SIZE_HALF_EXTENT[s] for s in SIZES),
        identity: str = "factors",
        visible_objects: int | None = None,
    ) -> None:
        super().__init__()
        if num_objects < 1:
            raise ValueError(f"num_objects must be >= 1, got {num_objects}")
        if position_dims not in (2, 3):
            raise ValueError(f"position_dims must be 2 (xy) or 3 (xyz), got {position_dims}")
        factor_sizes = tuple(int(n) for n in factor_sizes)
        if not factor_sizes or min(factor_sizes) < 1:
            raise ValueError(f"factor_sizes must be positive vocabulary sizes, got {factor_sizes}")
        need = max(position_dims, *factor_sizes)
        block_dim = need if block_dim is None else int(block_dim)
        if block_dim < need:
            raise ValueError(f"block_dim {block_dim} is smaller than the widest block ({need}: {factor_sizes})")
        if len(position_center) != 3 or len(goal_ee_pos) != 3:
            raise ValueError("position_center and goal_ee_pos must be xyz triples")
        self.num_objects = num_objects
        if visible_objects is not None and not 0 <= int(visible_objects) <= num_objects:
            raise ValueError(f"visible_objects must be in 0..num_objects={num_objects} (or null), got {visible_objects}")
        self.visible_objects = num_objects if visible_objects is None else int(visible_objects)
        self.factor_sizes = factor_sizes
        self.position_dims = position_dims
        self.position_scale = float(position_scale)
        self.block_dim = block_dim
        self.table_height = float(table_height)
        if identity not in IDENTITIES:
            raise ValueError(f"identity={identity!r}; allowed values are {list(IDENTITIES)}")
        self.identity = identity
        self.register_buffer("position_center", torch.tensor(position_center, dtype=torch.float32), persistent=False)
        self.register_buffer("goal_ee_pos", torch.tensor(goal_ee_pos, dtype=torch.float32), persistent=False)
        self.register_buffer(
            "size_half_extents", torch.tensor(size_half_extents, dtype=torch.float32), persistent=False
        )
        num_blocks = len(factor_sizes) + 1
        self._layout = SlotLayout(
            num_slots=num_objects + 2,
            slot_dim=num_blocks * block_dim,
            background=(0,),
            agent=(1,),
            objects=tuple(range(2, num_objects + 2)),
            num_blocks=num_blocks,
            position_blocks=(0,),
        )

    @property
    def layout(self) -> SlotLayout:
        return self._layout

    def position_block(self, pos: torch.Tensor) -> torch.Tensor:
        """``pos [*, 3]`` in metres -> ``[*, block_dim]`` normalised, zero-padded position block."""
        if pos.shape[-1] != 3:
            raise ValueError(f"positions must be [*, 3] (xyz), got {tuple(pos.shape)}")
        p = (pos.float() - self.position_center) * self.position_scale
        p = p[..., : self.position_dims]
        return nn.functional.pad(p, (0, self.block_dim - self.position_dims))

    def factor_blocks(self, object_factors: torch.Tensor) -> torch.Tensor:
        """``[*, K, F]`` integer ids -> ``[*, K, F * block_dim]`` zero-padded one-hots."""
        f = len(self.factor_sizes)
        if object_factors.shape[-1] != f or object_factors.dtype.is_floating_point:
            raise ValueError(
                f"object_factors must be integer [*, K, {f}] (columns with vocab sizes {self.factor_sizes}), "
                f"got {tuple(object_factors.shape)} {object_factors.dtype}"
            )
        blocks = []
        for j, n in enumerate(self.factor_sizes):
            ids = object_factors[..., j].long()
            if ids.numel() and (ids.min() < 0 or ids.max() >= n):
                raise ValueError(f"object_factors column {j} has ids outside [0, {n}): {ids.unique().tolist()}")
            blocks.append(nn.functional.one_hot(ids, self.block_dim).float())
        return torch.cat(blocks, dim=-1)

    def identity_blocks(self, object_factors: torch.Tensor) -> torch.Tensor:
        """The non-position blocks ``[*, K, F * block_dim]`` of the object slots (see ``identity``)."""
        blocks = self.factor_blocks(object_factors)  # validates the ids whatever the mode
        if self.identity == "factors":
            return blocks
        blocks = torch.zeros_like(blocks)
        if self.identity == "index":
            k = self.num_objects
            blocks[..., :k] = torch.eye(k, dtype=blocks.dtype, device=blocks.device)
        return blocks

    def _assemble(self, object_pos: torch.Tensor, object_factors: torch.Tensor, ee_pos: torch.Tensor) -> torch.Tensor:
        k = self.num_objects
        if object_pos.shape[-2:] != (k, 3):
            raise ValueError(f"object_pos must be [*, {k}, 3] (num_objects={k}), got {tuple(object_pos.shape)}")
        if object_factors.shape[-2] != k:
            raise ValueError(f"object_factors must be [*, {k}, F] (num_objects={k}), got {tuple(object_factors.shape)}")
        lead = torch.broadcast_shapes(object_pos.shape[:-2], object_factors.shape[:-2], ee_pos.shape[:-1])
        d = self._layout.slot_dim
        objects = torch.cat([self.position_block(object_pos), self.identity_blocks(object_factors)], dim=-1)
        if self.visible_objects < k:  # hidden objects: zero slots (see the module doc)
            visible = (torch.arange(k, device=objects.device) < self.visible_objects).to(objects.dtype)
            objects = objects * visible[:, None]
        agent = nn.functional.pad(self.position_block(ee_pos), (0, d - self.block_dim))
        background = objects.new_zeros(*lead, 1, d)
        return torch.cat(
            [background, agent.expand(*lead, d).unsqueeze(-2), objects.expand(*lead, k, d)], dim=-2
        )

    def encode_state(self, object_pos: torch.Tensor, object_factors: torch.Tensor, ee_pos: torch.Tensor) -> torch.Tensor:
        """``object_pos [*, K, 3]``, ``object_factors [*, K, F]``, ``ee_pos [*, 3]`` -> ``slots [*, K + 2, D]``."""
        return self._assemble(object_pos, object_factors, ee_pos)

    forward = encode_state

    def goal_object_pos(
        self, desired_goal: torch.Tensor, object_factors: torch.Tensor, object_pos: torch.Tensor | None = None
    ) -> torch.Tensor:
        """xyz of the objects at the goal: ``desired_goal`` xy, height from ``object_pos`` or table + half extent."""
        if desired_goal.shape[-2:] != (self.num_objects, 2):
            raise ValueError(f"desired_goal must be [*, {self.num_objects}, 2], got {tuple(desired_goal.shape)}")
        if object_pos is not None:
            z = object_pos[..., 2].float()
        else:
            size = object_factors[..., 1].long()  # column 1 is size (attributes.FACTOR_NAMES)
            if size.numel() and (size.min() < 0 or size.max() >= len(self.size_half_extents)):
                raise ValueError(f"size ids outside [0, {len(self.size_half_extents)}): {size.unique().tolist()}")
            z = self.table_height + self.size_half_extents[size]
        z = z.expand(desired_goal.shape[:-1])
        return torch.cat([desired_goal.float(), z.unsqueeze(-1)], dim=-1)

    def encode_goal(
        self,
        desired_goal: torch.Tensor,
        object_factors: torch.Tensor,
        object_pos: torch.Tensor | None = None,
        goal_ee_pos: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Goal slots ``[*, K + 2, D]`` from ``desired_goal [*, K, 2]`` (see module doc for height and agent)."""
        pos = self.goal_object_pos(desired_goal, object_factors, object_pos)
        ee = self.goal_ee_pos if goal_ee_pos is None else goal_ee_pos.float()
        return self._assemble(pos, object_factors, ee.expand(*pos.shape[:-2], 3))

    def encode_tensordict(self, td) -> tuple[torch.Tensor, torch.Tensor]:
        """``(slots, goal_slots)`` from an env TensorDict with ``object_pos, object_factors, ee_pos, desired_goal``."""
        missing = [k for k in ("object_pos", "object_factors", "ee_pos", "desired_goal") if k not in td.keys()]
        if missing:
            raise KeyError(f"StateEncoder needs env keys {missing} (have {sorted(map(str, td.keys()))})")
        slots = self.encode_state(td["object_pos"], td["object_factors"], td["ee_pos"])
        goal_ee = td.get("goal_ee_pos", None)
        goal = self.encode_goal(td["desired_goal"], td["object_factors"], td["object_pos"], goal_ee)
        return slots, goal
