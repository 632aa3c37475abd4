"""blockrl.config.validate: every tool's shipped config passes, each bad value fails with its one-line message,
and the schema's allowed words still equal the constants of the code that reads them."""
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from blockrl.config import ConfigError, schema, validate
from blockrl.utils.errors import UserError

CONF = Path(__file__).resolve().parents[1] / "blockrl" / "conf"
SCALES = sorted(p.stem for p in (CONF / "scale").glob("*.yaml"))


def _compose(name, overrides=()):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name=name, overrides=["out=/tmp/blockrl-schema-test", *overrides])


def _inputs(tmp_path):
    """Command-line values for each tool's required inputs, pointing at things that exist."""
    ckpt = tmp_path / "checkpoint.pt"
    ckpt.write_bytes(b"x")
    return {"train": [], "eval": [f"run={tmp_path}"], "pretrain": ["data=synthetic"],
            "analyze": [f"checkpoint={ckpt}", f"data={tmp_path}"], "generate": [], "render": [],
            "report": [f"runs=[{tmp_path}]"], "quickstart": []}


@pytest.mark.parametrize("scale", SCALES)
def test_every_shipped_config_is_valid(tmp_path, scale):
    for tool, extra in _inputs(tmp_path).items():
        over = [] if tool in ("report", "quickstart") else [f"scale={scale}"]  # their configs have no scale group
        validate(_compose(tool, [*over, *extra]), tool)


def test_every_group_option_is_valid():
    for group in ("env", "policy", "encoder", "experiment"):
        for option in sorted(p.stem for p in (CONF / group).glob("*.yaml")):
            validate(_compose("train", [f"{group}={option}"]), "train")
    for option in ("franka3d", "clevr3d"):
        validate(_compose("generate", [f"dataset={option}"]), "generate")


@pytest.mark.parametrize("override, message", [
    ("rl.batch_size=-3", "rl.batch_size=-3: must be an integer > 0"),
    ("rl.batch_size=abc", "rl.batch_size=abc: must be an integer > 0"),
    ("rl.batch_size=2.5", "rl.batch_size=2.5: must be an integer > 0"),
    ("rl.batch_size=true", "rl.batch_size=true: must be an integer > 0"),
    ("scale.rl.batch_size=0", "rl.batch_size=0 (from scale.rl.batch_size): must be an integer > 0"),
    ("rl.lr=0", "rl.lr=0: must be a number > 0"),
    ("rl.lr=-1e-4", "rl.lr=-0.0001: must be a number > 0"),
    ("rl.utd_ratio=0", "rl.utd_ratio=0: must be a number > 0"),
    ("rl.num_envs=0", "rl.num_envs=0: must be an integer > 0"),
    ("frames=0", "frames=0: must be an integer > 0 (or a list of them, one per object count)"),
    ("env.num_objects=5", "env.num_objects=5: must be an integer in 1..4"),
    ("env.num_objects=0", "env.num_objects=0: must be an integer in 1..4"),
    ("rl.target_update=often", "rl.target_update=often: must be one of step, iteration"),
    ("device=gpu", "device=gpu: must be auto, cpu, cuda or cuda:N"),
    ("rl.her_ratio=1.5", "rl.her_ratio=1.5: must be a number in [0, 1]"),
    ("wandb=maybe", "wandb=maybe: must be true or false"),
    ("policy.matcher=greedy", "policy.matcher=greedy: must be one of auto, bruteforce, scipy"),
    ("rl=3", "rl=3: must be a section of settings (key: value)"),
    ("env.split=test", "env.split=test: must be one of train, id, cg, cg_same_color, ood"),
    ("rl.target_value_range=[0,-100]",
     "rl.target_value_range=[0,-100]: must be null or [low,high] with low <= high, each a number"),
    ("threads=0", "threads=0: must be null or an integer > 0"),
])
def test_train_bad_value_names_key_value_and_what_is_allowed(override, message):
    with pytest.raises(ConfigError) as err:
        validate(_compose("train", [override]), "train")
    assert str(err.value) == message
    assert isinstance(err.value, UserError) and isinstance(err.value, ValueError)


@pytest.mark.parametrize("overrides, message", [
    (["env.num_objects=1", "env.moving_objects=2"], "env.moving_objects=2: must be <= env.num_objects (1)"),
    (["env.num_objects=3", "frames=[10,20]"],
     "frames=[10,20]: has no entry for env.num_objects=3 (give one value per object count 1..3, or one number)"),
    (["policy.embed_dim=30", "policy.num_heads=4"], "policy.num_heads=4: must divide policy.embed_dim (30)"),
    (["env.num_objects=1", "rl.reward_objects=2"], "rl.reward_objects=2: must be <= env.num_objects (1)"),
    (["rl.shuffle_tags=true", "encoder.identity=factors"],
     "rl.shuffle_tags=true: needs encoder=state with encoder.identity=index (encoder.identity=factors)"),
    (["policy=eit", "policy.critic=bt"], "policy.critic=bt: policy=eit takes one of eit, mlp"),
    (["env.num_objects=2", "rl.curriculum.moving_objects=[1]"],
     "rl.curriculum.moving_objects=[1] must end at the task, env.num_objects=2 moving objects"),
    (["env.num_objects=2", "rl.curriculum.moving_objects=[1,2]", "env.moving_objects=1"],
     "rl.curriculum.moving_objects=[1, 2] and env.moving_objects=1 both set how many objects move in training; "
     "set one of them"),
])
def test_train_values_that_contradict_each_other(overrides, message):
    with pytest.raises(ConfigError) as err:
        validate(_compose("train", overrides), "train")
    assert str(err.value) == message


def test_required_values_and_inputs_of_the_other_tools(tmp_path):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="report")
    with pytest.raises(ConfigError, match=r"^out is required: give out=\.\.\., the folder"):
        validate(cfg, "report")
    cases = [
        ("analyze", [f"checkpoint={tmp_path / 'nope.pt'}", f"data={tmp_path}"],
         f"checkpoint={tmp_path / 'nope.pt'}: must be an existing file (not found)"),
        ("analyze", [f"checkpoint={tmp_path}", f"data={tmp_path}"], f"checkpoint={tmp_path}: must be an existing file"),
        ("pretrain", [f"data={tmp_path / 'd'}"], f"data={tmp_path / 'd'}: must be an existing folder or synthetic "
                                                  "(not found)"),
        ("pretrain", ["data=synthetic", "optim.decay=linear"], "optim.decay=linear: must be one of cosine, exp, none"),
        ("eval", [f"run={tmp_path}", "settings=[IID]"], "settings=[IID]: each must be one of ID, CG, CG (same color), "
                                                          "OOD (the keys of env_settings)"),
        ("eval", [f"run={tmp_path}", "video_format=avi"], "video_format=avi: must be one of gif, mp4"),
        ("generate", ["workers=0"], "workers=0: must be an integer > 0"),
        ("render", ["env.cameras=[top]"], "env.cameras=[top]: must be a non-empty list, each one of front, left, "
                                           "right or random:N (N hemisphere cameras drawn per episode)"),
    ]
    for tool, overrides, message in cases:
        with pytest.raises(ConfigError) as err:
            validate(_compose(tool, overrides), tool)
        assert str(err.value) == message, tool
    validate(_compose("render", ["env.cameras=random:3"]), "render")
    quick = _compose("quickstart")
    quick.policy = "gpt"  # (on the command line Hydra reads policy= as the group, which quickstart does not compose)
    with pytest.raises(ConfigError) as err:
        validate(quick, "quickstart")
    assert str(err.value) == "policy=gpt: must be one of bt, eit, mlp"


def test_allowed_words_equal_the_code_constants():
    """The schema copies these to validate without importing torch; a drift would refuse (or pass) wrong values."""
    from blockrl.cli.analyze import MATCH_MODES
    from blockrl.cli.eval import VIEW_SETTINGS
    from blockrl.data.franka3d import ROBOT_POSES
    from blockrl.encoders.block_slot import BlockSlotUpdate
    from blockrl.encoders.decoder import DECODERS
    from blockrl.encoders.scene_model import MASK_LOSSES, SLOT_UPDATES
    from blockrl.encoders.slot_attention import INIT_MODES
    from blockrl.encoders.state import IDENTITIES
    from blockrl.envs.attributes import SHAPES, SPLITS
    from blockrl.envs.cameras import FIXED_CAMERA_SPECS
    from blockrl.envs.env import MAX_OBJECTS, MOVING_ORDERS
    from blockrl.policies.bt import ACTION_ENCODERS, SLOT_TOKENS
    from blockrl.policies.factory import BT_CRITICS, EIT_CRITICS
    from blockrl.policies.matching import MATCHERS
    from blockrl.policies.per_object import CRITIC_FORMS, PER_OBJECT_STATIC
    from blockrl.replay.her import GOAL_SOURCES, HER_OBJECTS

    pairs = [(schema.MATCH_MODES, MATCH_MODES), (schema.VIEW_SETTINGS, VIEW_SETTINGS),
             (schema.ROBOT_POSES, ROBOT_POSES), (schema.READOUTS, BlockSlotUpdate.READOUTS),
             (schema.DECODERS, tuple(DECODERS)), (schema.MASK_LOSSES, MASK_LOSSES), (schema.SLOT_UPDATES, SLOT_UPDATES),
             (schema.SLOT_INITS, INIT_MODES), (schema.IDENTITIES, IDENTITIES), (schema.SHAPES, SHAPES),
             (schema.SPLITS, SPLITS), (schema.FIXED_CAMERAS, tuple(FIXED_CAMERA_SPECS)),
             (schema.MOVING_ORDERS, MOVING_ORDERS), (schema.ACTION_ENCODERS, ACTION_ENCODERS),
             (schema.SLOT_TOKENS, SLOT_TOKENS), (schema.BT_CRITICS, BT_CRITICS), (schema.EIT_CRITICS, EIT_CRITICS), (schema.MATCHERS, MATCHERS),
             (schema.CRITIC_FORMS, CRITIC_FORMS), (schema.PER_OBJECT_STATIC, PER_OBJECT_STATIC),
             (schema.GOAL_SOURCES, GOAL_SOURCES), (schema.HER_OBJECTS, HER_OBJECTS)]
    for ours, theirs in pairs:
        assert set(ours) == set(theirs), (ours, theirs)
    assert schema.MAX_OBJECTS == MAX_OBJECTS


def test_every_yaml_key_a_user_types_has_a_rule():
    """Each scalar key of the tools' own YAML files (not the groups' sizes) is checked by some rule."""
    from omegaconf import OmegaConf

    unchecked = {"env_settings.ID", "env_settings.CG", "env_settings.CG (same color)", "env_settings.OOD"}
    for tool, tables in schema.TOOLS.items():
        known = {k for t in tables for k in t}
        raw = OmegaConf.to_container(OmegaConf.load(CONF / f"{tool}.yaml"), resolve=False)
        raw.pop("defaults", None)
        for key in _leaves(raw):
            if key in unchecked or any(key.startswith(p + ".") for p in ("loader",)):
                continue
            assert key in known or key.rsplit(".", 1)[0] in known, f"{tool}: {key}"


def _leaves(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict) and v:
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}"


def test_whole_floats_are_integers_as_users_type_them():
    """``frames=1e5`` is what a user types for 100000 (the tools cast with int); ``frames=1.5`` is not a count."""
    validate(_compose("train", ["frames=1e5", "rl.buffer_size=1e4"]), "train")
    with pytest.raises(ConfigError, match=r"^frames=1.5: must be an integer > 0"):
        validate(_compose("train", ["frames=1.5"]), "train")
