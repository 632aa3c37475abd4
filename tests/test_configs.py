"""Every entry point's config composes at every scale with every option of its groups, and a bad group option
fails at config time naming the allowed values."""
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from omegaconf import OmegaConf

CONF = Path(__file__).resolve().parents[1] / "blockrl" / "conf"
ENTRY_POINTS = sorted(p.stem for p in CONF.glob("*.yaml") if p.stem != "common")
SCALES = sorted(p.stem for p in (CONF / "scale").glob("*.yaml"))


def _compose(name, overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name=name, overrides=["out=/tmp/blockrl-config-test", *overrides])
    OmegaConf.resolve(cfg)  # every interpolation resolves
    return cfg


def _choices(name):
    """The config groups an entry point composes (Hydra's runtime choices)."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name=name, overrides=["out=/tmp/x"], return_hydra_config=True)
    return list(cfg.hydra.runtime.choices)


def test_every_entry_point_has_a_console_script():
    pyproject = (CONF.parents[1] / "pyproject.toml").read_text()
    import importlib

    from blockrl.utils import cli

    for name in ENTRY_POINTS:
        assert f'blockrl-{name} = "blockrl.utils.cli:{name}"' in pyproject, name
        assert callable(cli.COMMANDS[name]), name
        module = importlib.import_module(f"blockrl.cli.{name}")  # the light entry point runs this module's main
        assert callable(module.main), name


@pytest.mark.parametrize("scale", SCALES)
@pytest.mark.parametrize("name", ENTRY_POINTS)
def test_entry_point_config_composes_at_every_scale(name, scale):
    cfg = _compose(name, [f"scale={scale}"] if "scale" in _choices(name) else [])
    assert cfg.out == "/tmp/blockrl-config-test"


@pytest.mark.parametrize("name", ENTRY_POINTS)
def test_every_group_option_composes(name):
    for group in (g for g in _choices(name) if not g.startswith("hydra") and g != "scale"):
        options = sorted(p.stem for p in (CONF / group).glob("*.yaml")) if (CONF / group).is_dir() else []
        for option in options:
            _compose(name, [f"{group}={option}"])


def test_bad_group_option_names_the_allowed_values():
    with pytest.raises(ConfigCompositionException) as err:
        _compose("train", ["encoder=nope"])
    msg = str(err.value)
    assert "encoder/nope" in msg and "blockslot" in msg and "state" in msg


def test_a_user_config_folder_adds_an_option_without_touching_blockrl(tmp_path):
    (tmp_path / "policy").mkdir()
    (tmp_path / "policy" / "wide_mlp.yaml").write_text(
        "defaults:\n  - mlp\n  - _self_\nmlp_hidden: 512\n")
    cfg = _compose("train", [f"hydra.searchpath=[file://{tmp_path}]", "policy=wide_mlp"])
    assert cfg.policy.mlp_hidden == 512
    policy = instantiate(cfg.policy)
    assert type(policy) is type(instantiate(_compose("train", ["policy=mlp"]).policy))


def test_each_scale_says_where_its_rl_settings_come_from():
    """scale=paper keeps Table 6 (HER 0.3, one constant lr); scale=small follows what learned on a CPU."""
    paper, small = (_compose("train", [f"scale={s}"]).rl for s in ("paper", "small"))
    assert paper.her_ratio == 0.3 and paper.lr_drop.at_success is None and paper.moved_fraction == 0.0
    assert small.her_ratio == 0.8 and small.lr_drop.at_success == 0.85 and small.lr_drop.lr == 1e-4
    assert _compose("train", ["scale=small", "rl.lr_drop.at_success=null"]).rl.lr_drop.at_success is None


def test_analyze_config_has_no_checkpoint_rewrite_and_image_encoders_take_a_layout():
    """blockrl-analyze never writes the checkpoint (no update_checkpoint key); every image encoder config has
    ``checkpoint`` and ``layout`` (blockrl's keys, null by default)."""
    assert "update_checkpoint" not in _compose("analyze", ["checkpoint=x", "data=y"])
    for option in sorted(p.stem for p in (CONF / "encoder").glob("*.yaml") if p.stem != "state"):
        enc = _compose("train", [f"encoder={option}"]).encoder
        assert enc.checkpoint is None and enc.layout is None, option
