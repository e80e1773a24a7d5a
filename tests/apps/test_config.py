"""The real config tree composes, instantiates and rejects bad keys at start-up (A1 style)."""

from __future__ import annotations

from pathlib import Path

import hydra
import pytest
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import ValidationError

from drope_traj.apps.config import validate_targets
from drope_traj.core.paths import CONF_DIR
from drope_traj.model.module import DRoPETrajModule

MODEL_VARIANTS = sorted(p.stem for p in (CONF_DIR / "model").glob("*.yaml") if p.stem != "default")
EXPERIMENTS = sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))
TINY_NET = ["model.net.dim=32", "model.net.num_layers=1"]


def test_paper_variants_have_model_configs() -> None:
    assert {"head_by_head", "intra_head", "rpe", "rope_only", "scene_centric"} <= set(
        MODEL_VARIANTS
    )


def test_default_train_config_composes_and_validates(compose_cfg) -> None:
    cfg = compose_cfg("train")
    validate_targets(cfg)
    assert cfg.model.net.attention._target_.endswith("HeadByHeadAttention")
    assert cfg.logger.wandb.offline is True
    assert Path(cfg.paths.data_dir) == Path(cfg.paths.root_dir) / "data"
    assert cfg.model.action_space == cfg.data.action_space


@pytest.mark.parametrize("variant", MODEL_VARIANTS)
def test_every_model_variant_instantiates(compose_cfg, variant: str) -> None:
    cfg = compose_cfg("train", [f"model={variant}", *TINY_NET])
    validate_targets(cfg)
    model = hydra.utils.instantiate(cfg.model)
    assert isinstance(model, DRoPETrajModule)
    attn = model.net.blocks[0].a2a_attn
    # Stated independently of the YAML, so a model file that switches the wrong variant fails.
    expected = {
        "head_by_head": "HeadByHeadAttention",
        "intra_head": "IntraHeadAttention",
        "plain": "PlainAttention",
        "rope_only": "RoPEOnlyAttention",
        "rpe": "RPEAttention",
        "scene_centric": "SceneCentricAttention",
    }
    assert type(attn).__name__ == expected[variant], f"model={variant} built {type(attn).__name__}"
    assert model.net.num_actions == model.action_space.num_actions


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_composes(compose_cfg, experiment: str) -> None:
    cfg = compose_cfg("train", [f"experiment={experiment}"])
    validate_targets(cfg)
    if cfg.trainer.accelerator == "cpu":
        hydra.utils.instantiate(cfg.trainer, logger=False)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_composes_for_eval_too(compose_cfg, experiment: str) -> None:
    """A run's checkpoints are scored with drope-eval and the run's own overrides (the learning
    curve, the Table 2 jobs): every experiment composes for drope-eval as for drope-train."""
    cfg = compose_cfg("eval", [f"experiment={experiment}", "ckpt_path=some.ckpt"])
    validate_targets(cfg)


@pytest.mark.parametrize("trainer", ["cpu", "gpu", "ddp", "ddp_sim"])
def test_trainer_configs_compose(compose_cfg, trainer: str) -> None:
    cfg = compose_cfg("train", [f"trainer={trainer}"])
    validate_targets(cfg)
    if trainer in ("cpu", "ddp_sim"):
        hydra.utils.instantiate(cfg.trainer, logger=False)


def test_eval_config_composes(compose_cfg) -> None:
    cfg = compose_cfg("eval", ["ckpt_path=some.ckpt"])
    validate_targets(cfg)
    assert cfg.split == "test"


def test_misspelt_cli_key_fails_with_its_name(compose_cfg) -> None:
    with pytest.raises(ConfigCompositionException, match="max_epoch"):
        compose_cfg("train", ["trainer.max_epoch=3"])


def test_wrong_top_level_type_fails_at_composition(compose_cfg) -> None:
    with pytest.raises(ConfigCompositionException) as info:
        compose_cfg("train", ["seed=abc"])
    assert "seed" in str(info.value) + str(info.value.__cause__)


def test_misspelt_key_inside_a_component_is_reported_with_full_key(compose_cfg) -> None:
    cfg = compose_cfg("train")
    OmegaConf.set_struct(cfg, False)
    cfg.model.net.dimm = 32
    cfg.trainer.max_epochs = "abc"
    with pytest.raises(ValueError) as info:
        validate_targets(cfg)
    assert "model.net.dimm" in str(info.value) and "trainer.max_epochs" in str(info.value)


@pytest.mark.parametrize("variant", ["intra_head", "rope_only", "scene_centric"])
def test_attention_keys_passed_on_to_the_base_class_are_still_checked(compose_cfg, variant) -> None:
    """These variants declare their own options and pass the rest (``**kwargs``) to the base."""
    cfg = compose_cfg("train", [f"model={variant}"])
    OmegaConf.set_struct(cfg, False)
    cfg.model.net.attention.max_wavelenght = 10.0
    cfg.model.net.attention.dropout = "high"
    with pytest.raises(ValueError) as info:
        validate_targets(cfg)
    assert "model.net.attention.max_wavelenght" in str(info.value)
    assert "model.net.attention.dropout: expected float" in str(info.value)


def test_an_option_a_variant_withholds_from_its_base_fails_validation(compose_cfg) -> None:
    """RoPE-only passes the rotary options on but has no DRoPE pairs, hence no ``harmonics``."""
    cfg = compose_cfg("train", ["model=rope_only"])
    OmegaConf.set_struct(cfg, False)
    cfg.model.net.attention.harmonics = [1, 2]
    with pytest.raises(ValueError, match=r"model\.net\.attention\.harmonics: .* no argument"):
        validate_targets(cfg)
    hbh = compose_cfg("train", ["model=head_by_head"])
    OmegaConf.set_struct(hbh, False)
    hbh.model.net.attention.harmonics = [1, 2]
    validate_targets(hbh)  # head-by-head takes it


def test_schema_rejects_unknown_top_level_key_from_a_file(tmp_path: Path) -> None:
    from drope_traj.apps.config import TrainConfig

    schema = OmegaConf.structured(TrainConfig)
    with pytest.raises(Exception) as info:
        OmegaConf.merge(schema, {"tsk_name": "x"})
    assert "tsk_name" in str(info.value)
    with pytest.raises(ValidationError):
        OmegaConf.merge(schema, {"train": "maybe"})


def test_the_labellers_yaml_defaults_are_the_codes(compose_cfg) -> None:
    """One home for the labeller's weights: conf/preprocess.yaml states kinematics' defaults."""
    from drope_traj.data.scene import SceneConfig
    from drope_traj.kinematics import DEFAULT_HEADING_WEIGHT, DEFAULT_SPEED_WEIGHT
    from drope_traj.model.closed_loop import ClosedLoopTraining
    from drope_traj.model.recovery import LateralRecovery

    scene = compose_cfg("preprocess").scene
    assert (scene.heading_weight, scene.speed_weight) == (
        DEFAULT_HEADING_WEIGHT,
        DEFAULT_SPEED_WEIGHT,
    )
    for made in (SceneConfig(), ClosedLoopTraining(), LateralRecovery()):
        assert (made.heading_weight, made.speed_weight) == (
            scene.heading_weight,
            scene.speed_weight,
        )
