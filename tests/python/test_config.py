"""Typed training configs (training/config.py): every committed config loads, and an unknown key in
any section is refused with a message naming the key and its section, in the config files and in
the "config" metadata of exported models."""

import json
import pathlib

import pytest

from training.config import ConfigError, TrainingConfig, load_config

REPO = pathlib.Path(__file__).resolve().parents[2]
CONFIGS = sorted((REPO / "training" / "configs").glob("*.json"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_committed_configs_load_unchanged(path):
    raw = json.loads(path.read_text())
    cfg = load_config(path)
    # Every value written in the file arrives in its typed field (nothing dropped or renamed).
    for section in ("data", "train", "sampling"):
        for key, value in raw.get(section, {}).items():
            got = getattr(getattr(cfg, section), key)
            if key == "balance":
                got = {"power": got.power, "fixed": got.fixed}
            assert (list(got) if isinstance(got, tuple) else got) == value, f"{section}.{key}"
    for key, value in raw["model"].items():
        got = getattr(cfg.model, key)
        assert (list(got) if isinstance(got, tuple) else got) == value, f"model.{key}"
    # The plain form the checkpoint stores reads back to the same config.
    assert TrainingConfig.from_dict(cfg.to_dict()) == cfg


def test_defaults_are_the_trainers_old_fallbacks():
    cfg = TrainingConfig.from_dict({})
    t = cfg.train
    assert (t.steps, t.batch_size, t.lr, t.warmup, t.weight_decay, t.ema_decay, t.grad_clip) == (
        20000, 64, 2e-4, 500, 0.01, 0.999, 1.0,
    )  # fmt: skip
    assert (t.max_frames, t.save_minutes, t.seed, t.micro_batches, t.foot_loss, t.velocity_loss) == (
        None, 5.0, 0, 4, 0.0, 0.0,
    )  # fmt: skip
    assert cfg.data.kind == "bandai" and cfg.data.cache == ".cache/dataset" and cfg.data.balance is None
    assert cfg.sampling.guidance is None and cfg.model.base_dim == 512


@pytest.mark.parametrize(
    "config, named",
    [
        ({"model": {"num_head": 8}}, "'model.num_head' in section 'model'"),
        ({"data": {"chache": "x"}}, "'data.chache' in section 'data'"),
        ({"data": {"balance": {"powr": 0.5}}}, "'data.balance.powr' in section 'data.balance'"),
        ({"train": {"stpes": 10}}, "'train.stpes' in section 'train'"),
        ({"sampling": {"guidence": 2.0}}, "'sampling.guidence' in section 'sampling'"),
        ({"trian": {}}, "unknown config section 'trian'"),
    ],
)
def test_unknown_key_in_each_section_is_refused_by_name(config, named):
    with pytest.raises(ConfigError, match="unknown config") as e:
        TrainingConfig.from_dict(config)
    assert named in str(e.value)


@pytest.mark.parametrize(
    "config, message",
    [
        ({"train": {"steps": "10"}}, "'train.steps' must be an integer"),
        ({"train": {"lr": True}}, "'train.lr' must be a number"),
        ({"model": {"dim_mults": 2}}, "'model.dim_mults' must be a list"),
        ({"data": {"kind": "hml"}}, "'data.kind' must be 'bandai', 'humanml3d' or 'mixture'"),
        ({"data": {"balance": []}}, "'data.balance' must be an object"),
    ],
)
def test_wrong_types_are_refused_by_name(config, message):
    with pytest.raises(ConfigError) as e:
        TrainingConfig.from_dict(config)
    assert message in str(e.value)


def test_trainer_command_refuses_an_unknown_key_before_training(tmp_path):
    from training import train

    cfg = json.loads((REPO / "training" / "configs" / "tiny.json").read_text())
    cfg["train"]["micro_batch"] = 2
    path = tmp_path / "typo.json"
    path.write_text(json.dumps(cfg))
    with pytest.raises(SystemExit) as e:
        train.main(["--config", str(path), "--run-dir", str(tmp_path / "run")])
    assert "typo.json" in str(e.value) and "'train.micro_batch'" in str(e.value)
    assert not (tmp_path / "run").exists()


def test_exported_model_config_with_an_unknown_key_is_refused():
    from training.eval.model import EvaluatorConfig
    from training.model.motionclr import MotionCLRConfig

    with pytest.raises(ConfigError, match="'model.cfg_scale'"):
        MotionCLRConfig.from_dict({"base_dim": 32, "cfg_scale": 2.5})
    with pytest.raises(ConfigError, match="'evaluator.embed_dims'"):
        EvaluatorConfig.from_dict({"embed_dims": 128})
