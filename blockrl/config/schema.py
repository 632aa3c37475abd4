"""What every tool's config values may be: one table of ``key -> rule`` per config file and per config group.

The tables follow ``blockrl/conf``: :data:`COMMON` (``common.yaml``), one table per tool (``train.yaml``, ...) and
one per group option kind (``env``, ``policy``, ``encoder``, ``dataset``). :data:`TOOLS` says which tables a tool's
composed config is checked against; a key that a composed config does not hold (another group option has other
keys) is skipped. The allowed words repeat constants of the code that reads them (``blockrl.envs.attributes.SPLITS``,
``blockrl.policies.matching.MATCHERS``, ...) so that validating imports nothing heavy; ``tests/test_config_schema.py``
checks that each copy still equals its source.
"""
from __future__ import annotations

from pathlib import Path

from blockrl.config.rules import (DEVICE, AnyOf, Bool, Choice, ExistingPath, Float, Int, Interval, ListOf, Mapping,
                                  Optional, Pattern, PerObjects, Str)

MAX_OBJECTS = 4  # blockrl.envs.env.MAX_OBJECTS
SPLITS = ("train", "id", "cg", "cg_same_color", "ood")  # blockrl.envs.attributes.SPLITS
SHAPES = ("cube", "cylinder", "cone", "sphere")  # blockrl.envs.attributes.SHAPES
FIXED_CAMERAS = ("front", "left", "right")  # blockrl.envs.cameras.FIXED_CAMERA_SPECS
MOVING_ORDERS = ("random", "first")  # blockrl.envs.env.MOVING_ORDERS
MATCHERS = ("auto", "bruteforce", "scipy")  # blockrl.policies.matching.MATCHERS
ACTION_ENCODERS = ("linear", "mlp")  # blockrl.policies.bt.ACTION_ENCODERS
SLOT_TOKENS = ("all", "agents")  # blockrl.policies.bt.SLOT_TOKENS
BT_CRITICS = ("bt", "eit", "mlp")  # blockrl.policies.factory.BT_CRITICS
EIT_CRITICS = ("eit", "mlp")  # blockrl.policies.factory.EIT_CRITICS
CRITIC_FORMS = ("flat", "per_object")  # blockrl.policies.per_object.CRITIC_FORMS
PER_OBJECT_STATIC = ("keep", "zero")  # blockrl.policies.per_object.PER_OBJECT_STATIC
SLOT_UPDATES = ("vanilla", "blockslot", "all_blockslot")  # blockrl.encoders.scene_model.SLOT_UPDATES
MASK_LOSSES = ("paper", "bce", "balanced")  # blockrl.encoders.scene_model.MASK_LOSSES
SLOT_INITS = ("learned", "gaussian")  # blockrl.encoders.slot_attention.INIT_MODES
READOUTS = ("replace", "residual")  # blockrl.encoders.block_slot.BlockSlotUpdate.READOUTS
DECODERS = ("slot_mixer", "mixture")  # blockrl.encoders.decoder.DECODERS
IDENTITIES = ("factors", "index", "none")  # blockrl.encoders.state.IDENTITIES
GOAL_SOURCES = ("future_slots", "encoder")  # blockrl.replay.her.GOAL_SOURCES
HER_OBJECTS = ("joint", "independent")  # blockrl.replay.her.HER_OBJECTS
ROBOT_POSES = ("actions", "ik", "joints")  # blockrl.data.franka3d.ROBOT_POSES
VIEW_SETTINGS = ("id_multi", "ood_multi", "id_single", "ood_single")  # blockrl.cli.eval.VIEW_SETTINGS
MATCH_MODES = ("auto", "objects", "all")  # blockrl.cli.analyze.MATCH_MODES
LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")  # torchrl.objectives.utils.distance_loss

POS_INT, COUNT, FRACTION, POSITIVE = Int(min=1), Int(min=0), Float(ge=0, le=1), Float(gt=0)
SEED, THREADS = Int(min=0), Optional(Int(min=1))
CAMERAS = AnyOf(ListOf(Choice(*FIXED_CAMERAS), min_len=1),
                Pattern(r"random:[1-9][0-9]*", "random:N (N hemisphere cameras drawn per episode)"))

COMMON = {"out": Str(), "seed": SEED, "wandb": Bool(), "overwrite": Bool(), "debug": Bool()}

ENV = {  # conf/env/franka_push.yaml (FrankaPushEnv)
    "env": Mapping(), "env.num_objects": Int(1, MAX_OBJECTS), "env.cameras": CAMERAS, "env.image_size": Int(min=8),
    "env.split": Choice(*SPLITS), "env.heldout_pairs": ListOf(ListOf(Str(), length=2)),
    "env.shapes": ListOf(Choice(*SHAPES), min_len=1), "env.seed": SEED, "env.render": Bool(),
    "env.segmentation": Bool(), "env.action_scale": POSITIVE, "env.control_hz": POSITIVE,
    "env.physics_timestep": POSITIVE, "env.z_range": Interval(), "env.x_range": Interval(), "env.y_range": Interval(),
    "env.spawn_x": Interval(), "env.spawn_y": Interval(), "env.min_spacing": Float(ge=0),
    "env.success_radius": POSITIVE, "env.horizon": Optional(POS_INT), "env.terminate_on_success": Bool(),
    "env.ee_start": ListOf(Float(), length=3), "env.moving_objects": Optional(Int(1, MAX_OBJECTS)),
    "env.moving_order": Choice(*MOVING_ORDERS), "env.random_yaw": Bool(),
    "env.camera_sampler.target": ListOf(Float(), length=3), "env.camera_sampler.azimuth": Interval(),
    "env.camera_sampler.elevation": Interval(Float(ge=-90, le=90)), "env.camera_sampler.radius": Interval(POSITIVE),
    "env.camera_sampler.fovy": Float(gt=0, lt=180),
}

POLICY = {  # conf/policy/*.yaml
    "policy": Mapping(), "policy.action_dim": POS_INT, "policy.embed_dim": POS_INT, "policy.num_heads": POS_INT,
    "policy.mlp_hidden": POS_INT, "policy.head_layers": POS_INT, "policy.num_layers": POS_INT,
    "policy.self_layers": COUNT, "policy.action_encoder": Choice(*ACTION_ENCODERS), "policy.critic": Choice(*BT_CRITICS),
    "policy.critic_mlp_hidden": POS_INT, "policy._target_": Str(),
    "policy.slot_tokens": Choice(*SLOT_TOKENS), "policy.matcher": Choice(*MATCHERS), "policy.deactivate_vmap": Bool(),
    "policy.actor_objects": Optional(POS_INT), "policy.critic_objects": Optional(POS_INT),
    "policy.critic_form": Choice(*CRITIC_FORMS), "policy.per_object_static": Choice(*PER_OBJECT_STATIC),
}

ENCODER = {  # conf/encoder/*.yaml: the scene models' keys and the state encoder's
    "encoder": Mapping(), "encoder.checkpoint": Optional(ExistingPath("file")), "encoder.layout": Optional(ExistingPath()), "encoder.num_slots": POS_INT,
    "encoder.slot_dim": POS_INT, "encoder.num_agent_slots": COUNT, "encoder.slot_update": Choice(*SLOT_UPDATES),
    "encoder.num_blocks": Optional(POS_INT), "encoder.num_prototypes": POS_INT, "encoder.slot_iters": POS_INT,
    "encoder.slot_init": Choice(*SLOT_INITS), "encoder.memory_readout": Choice(*READOUTS),
    "encoder.memory_norm": Bool(), "encoder.slot_mlp_hidden": POS_INT, "encoder.lambda_bg": Float(ge=0),
    "encoder.lambda_agent": Float(ge=0), "encoder.mask_loss": Choice(*MASK_LOSSES), "encoder.render_chunk": POS_INT,
    "encoder.decoder.kind": Choice(*DECODERS), "encoder.slot_competition": Bool(),
    # encoder=state
    "encoder.num_objects": Int(1, MAX_OBJECTS), "encoder.position_dims": Choice(2, 3),
    "encoder.position_scale": POSITIVE, "encoder.position_center": ListOf(Float(), length=3),
    "encoder.block_dim": Optional(POS_INT), "encoder.goal_ee_pos": ListOf(Float(), length=3),
    "encoder.table_height": Float(), "encoder.identity": Choice(*IDENTITIES),
    "encoder.visible_objects": Optional(Int(0, MAX_OBJECTS)),
}

DATASET = {  # conf/dataset/*.yaml (Franka3DGenerator, Clevr3DGenerator)
    "dataset": Mapping(), "dataset.num_train": POS_INT, "dataset.num_test": POS_INT, "dataset.height": Int(min=8),
    "dataset.width": Int(min=8), "dataset.num_views": POS_INT, "dataset.num_objects": POS_INT,
    "dataset.split": Choice(*SPLITS), "dataset.shapes": ListOf(Choice(*SHAPES), min_len=1),
    "dataset.area": ListOf(POSITIVE, length=2), "dataset.robot_pose": Choice(*ROBOT_POSES),
    "dataset.num_actions": COUNT, "dataset.action_scale": POSITIVE, "dataset.joint_noise": Float(ge=0),
    "dataset.workspace_low": ListOf(Float(), length=3), "dataset.workspace_high": ListOf(Float(), length=3),
    "dataset.camera_target": ListOf(Float(), length=3), "dataset.azimuth": Interval(),
    "dataset.elevation": Interval(Float(ge=-90, le=90)), "dataset.radius": Interval(POSITIVE),
    "dataset.fovy": Float(gt=0, lt=180), "dataset.fixed_views": ListOf(Choice(*FIXED_CAMERAS)),
}

RL = {  # conf/train.yaml rl section
    "rl": Mapping(), "rl.num_envs": POS_INT, "rl.batch_size": POS_INT, "rl.buffer_size": PerObjects(POS_INT),
    "rl.warmup_episodes": COUNT, "rl.eval_every": COUNT, "rl.eval_episodes": POS_INT, "rl.eval_envs": POS_INT,
    "rl.checkpoint_every": COUNT, "rl.stop_success": Optional(FRACTION), "rl.max_minutes": Optional(POSITIVE),
    "rl.parallel": Bool(), "rl.eval_horizon": Optional(POS_INT),
    "rl.lr": POSITIVE, "rl.lr_drop.at_success": Optional(FRACTION), "rl.lr_drop.lr": POSITIVE,
    "rl.fused_adam": Bool(), "rl.compile": Bool(), "rl.gamma": FRACTION, "rl.tau": Float(gt=0, le=1),
    "rl.target_update": Choice("step", "iteration"), "rl.action_noise": Float(ge=0), "rl.epsilon": FRACTION,
    "rl.decay.final_fraction": FRACTION, "rl.decay.epoch_episodes": POS_INT, "rl.decay.start_epochs": Optional(COUNT),
    "rl.decay.end_epochs": Optional(COUNT), "rl.normalize_slots": Bool(), "rl.her_ratio": FRACTION,
    "rl.moved_fraction": FRACTION, "rl.shuffle_tags": Bool(), "rl.her_goal_source": Optional(Choice(*GOAL_SOURCES)),
    "rl.her_objects": Choice(*HER_OBJECTS), "rl.reward_objects": Optional(POS_INT),
    "rl.her_relabel_objects": Optional(POS_INT), "rl.utd_ratio": POSITIVE, "rl.n_step": POS_INT,
    "rl.curriculum": Mapping(), "rl.curriculum.moving_objects": Optional(ListOf(Int(1, MAX_OBJECTS), min_len=1)),
    "rl.curriculum.advance_at": Float(gt=0, le=1), "rl.curriculum.window": POS_INT,
    "rl.curriculum.max_stage_frames": Optional(POS_INT),
    "rl.policy_delay": POS_INT,
    "rl.target_noise": Float(ge=0), "rl.target_noise_clip": Float(ge=0), "rl.action_l2": Float(ge=0),
    "rl.reward_scale": POSITIVE, "rl.target_value_range": Optional(Interval()),
    "rl.loss_function": Choice(*LOSS_FUNCTIONS), "rl.demo_episodes": COUNT,
    "rl.demo_noise": Float(ge=0), "rl.demo_fraction": FRACTION, "rl.bc_weight": Float(ge=0), "rl.bc_q_filter": Bool(),
    "rl.views": Optional(ListOf(COUNT, min_len=1)),
}

TRAIN = {
    "frames": PerObjects(POS_INT), "resume": Bool(), "init_from": Optional(ExistingPath()),
    "init_normalizer": Choice("all", "varied", "none"), "progress": Bool(), "device": DEVICE, "threads": THREADS,
    **RL,
}

EVAL = {
    "run": AnyOf(ExistingPath(), ListOf(ExistingPath(), min_len=1)), "episodes": POS_INT, "seeds": POS_INT,
    "num_envs": POS_INT, "horizon": Optional(POS_INT), "env_settings": Mapping(),
    "settings": Optional(ListOf(Str(), min_len=1)), "view_settings": ListOf(Choice(*VIEW_SETTINGS), min_len=1),
    "single_view": COUNT, "videos": COUNT, "video_format": Choice("gif", "mp4"), "progress": Bool(),
    "threads": THREADS,
}

PRETRAIN = {
    "data": ExistingPath("dir", also=("synthetic",)), "loader": Optional(Mapping()),
    "loader.object_ray_fraction": FRACTION, "synthetic.num_train": POS_INT, "synthetic.num_test": POS_INT,
    "synthetic.num_views": Int(min=2), "synthetic.size": Int(min=8), "synthetic.num_objects": POS_INT,
    "synthetic.agent": Bool(), "steps": POS_INT, "batch_size": POS_INT, "num_input_views": POS_INT,
    "rays_per_scene": POS_INT, "optim.name": Choice("adam", "adamw"), "optim.lr": POSITIVE,
    "optim.betas": ListOf(Float(ge=0, lt=1), length=2), "optim.weight_decay": Float(ge=0),
    "optim.warmup_steps": COUNT, "optim.decay": Choice("cosine", "exp", "none"), "optim.min_lr_ratio": FRACTION,
    "optim.decay_rate": POSITIVE, "optim.decay_steps": Optional(POS_INT), "optim.grad_clip": Float(ge=0),
    "optim.fused": Bool(), "eval_every": COUNT, "eval_scenes": POS_INT, "ckpt_every": COUNT, "log_every": POS_INT,
    "render_chunk": POS_INT, "resume": Bool(), "mask_start": COUNT, "stop_at": Optional(POS_INT),
    "amp": Choice("auto", "bf16", "none"), "compile": Bool(), "device": DEVICE, "threads": THREADS,
    "progress": Bool(), "dataset_recipes": Mapping(),
}

ANALYZE = {
    "checkpoint": ExistingPath("file"), "data": ExistingPath("dir"), "part": Choice("train", "test"),
    "num_scenes": Optional(POS_INT), "batch_size": POS_INT, "num_input_views": POS_INT, "single_view": COUNT,
    "match_slots": Choice(*MATCH_MODES), "fg_ignore_ids": ListOf(COUNT), "device": DEVICE, "threads": THREADS,
    "dci.n_estimators": POS_INT, "dci.max_depth": POS_INT, "dci.num_bins": Int(min=2),
    "dci.train_frac": Float(gt=0, lt=1), "dci.num_blocks": POS_INT, "dci.position_threshold": FRACTION,
    "dci.seed": SEED, "kmeans.k": POS_INT, "kmeans.examples": COUNT, "kmeans.crop": POS_INT,
    "figures.scenes": COUNT, "figures.views": POS_INT, "curves": ListOf(Str()),
}

GENERATE = {
    "workers": POS_INT, "chunk_size": POS_INT, "max_scenes": Optional(POS_INT), "preview": Bool(),
    "preview_scenes": POS_INT, "progress": Bool(),
}

RENDER = {"episodes": POS_INT, "scale_up": POS_INT}

REPORT = {"runs": AnyOf(ExistingPath("dir"), ListOf(ExistingPath("dir"), min_len=1)), "copy_figures": Bool()}

CONF = Path(__file__).resolve().parents[1] / "conf"


def group_options(group: str) -> Choice:
    """The options of ``conf/<group>/`` (quickstart names them as plain strings, passed on to each stage)."""
    return Choice(*sorted(p.stem for p in (CONF / group).glob("*.yaml")))


QUICKSTART = {
    **{g: group_options(g) for g in ("scale", "dataset", "encoder", "policy")},
    "pretrain_steps": POS_INT, "state_frames": POS_INT, "state_policy": group_options("policy"),
    "state_scale": group_options("scale"), "state_eval_every": COUNT, "state_eval_episodes": POS_INT, "image_frames": POS_INT, "eval_episodes": POS_INT,
    "eval_seeds": POS_INT, **{f"stage_overrides.{s}": ListOf(Str()) for s in (
        "generate", "pretrain", "analyze", "train_state", "train_image", "eval_state", "eval_image")},
}

STUDY = {
    "scale": group_options("scale"), "dataset": group_options("dataset"), "num_objects": Int(1, MAX_OBJECTS),
    "frames": POS_INT, "seeds": ListOf(SEED, min_len=1), "rows": ListOf(group_options("experiment"), min_len=1), "pretrain_steps": Mapping(),
    "eval_episodes": POS_INT, "eval_seeds": POS_INT,
    **{f"stage_overrides.{s}": ListOf(Str()) for s in ("generate", "pretrain", "analyze", "train", "eval")},
}

TOOLS: dict[str, tuple[dict, ...]] = {
    "train": (COMMON, TRAIN, ENV, POLICY, ENCODER),
    "eval": (COMMON, EVAL),
    "pretrain": (COMMON, PRETRAIN, ENCODER),
    "analyze": (COMMON, ANALYZE),
    "generate": (COMMON, GENERATE, DATASET),
    "render": (COMMON, RENDER, ENV),
    "report": (COMMON, REPORT),
    "quickstart": (COMMON, QUICKSTART),
    "study": (COMMON, STUDY),
}

REQUIRED_TEXT = {  # what to give for a required (???) key, by key
    "out": "the folder this command writes to, e.g. out=runs/x", "data": "a dataset folder (blockrl-generate)",
    "checkpoint": "a checkpoint file, e.g. checkpoint=runs/enc/checkpoint.pt",
    "run": "a blockrl-train run folder (or a list of them)", "runs": "a list of run folders, e.g. runs='[a,b]'",
}
