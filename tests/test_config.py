from pathlib import Path

import pytest

from wvn.config import WVNConfig, config_to_dict, load_config, load_config_dict, preset
from wvn.errors import ConfigError


def test_paper_defaults() -> None:
    cfg = WVNConfig()
    assert cfg.segmentation.n_segments == 100
    assert cfg.confidence.k_sigma == 2.0
    assert cfg.learning.w_trav == 0.03
    assert cfg.learning.w_reco == 0.5
    assert cfg.learning.fpr == 0.15
    assert cfg.learning.lr == 1e-3
    assert cfg.learning.batch_size == 8
    # the bottleneck is calibrated to the default backbone's 112 channels (paper: 32 for DINO's 384)
    assert cfg.learning.hidden == (256, 8)


def test_unknown_key_is_named() -> None:
    with pytest.raises(ConfigError, match=r"learning\.lrr"):
        load_config_dict({"learning": {"lrr": 1.0}})
    with pytest.raises(ConfigError, match=r"unknown configuration key\(s\): nope"):
        load_config_dict({"nope": {}})


def test_bad_value_is_named() -> None:
    with pytest.raises(ConfigError, match=r"learning\.fpr"):
        load_config_dict({"learning": {"fpr": 1.5}})
    with pytest.raises(ConfigError, match=r"learning\.calibration_fraction"):
        load_config_dict({"learning": {"calibration_fraction": 0.9}})
    with pytest.raises(ConfigError, match=r"graph\.min_coverage must lie in \[0, 1\)"):
        load_config_dict({"graph": {"min_coverage": 1.0}})
    with pytest.raises(ConfigError, match=r"graph\.d_mis must be a number"):
        load_config_dict({"graph": {"d_mis": "far"}})
    with pytest.raises(ConfigError, match=r"backbone\.name must be one of"):
        load_config_dict({"backbone": {"name": "resnet"}})
    with pytest.raises(ConfigError, match=r"learning\.dropout"):
        load_config_dict({"learning": {"dropout": 1.0}})
    with pytest.raises(ConfigError, match=r"learning\.weight_decay"):
        load_config_dict({"learning": {"weight_decay": -0.1}})
    with pytest.raises(ConfigError, match=r"learning\.threshold_momentum"):
        load_config_dict({"learning": {"threshold_momentum": 1.0}})
    with pytest.raises(ConfigError, match=r"learning\.threshold must be one of"):
        load_config_dict({"learning": {"threshold": "otsu"}})


def test_dino_needs_weights() -> None:
    with pytest.raises(ConfigError, match=r"backbone\.weights"):
        load_config_dict({"backbone": {"name": "dino_vits8"}})


def test_yaml_round_trip(tmp_path: Path) -> None:
    import yaml

    cfg = load_config_dict({"learning": {"lr": 5e-4}, "backbone": {"input_size": [224, 320]}})
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(config_to_dict(cfg)))
    again = load_config(path)
    assert again == cfg
    assert again.backbone.input_size == (224, 320)


def test_yaml_rejects_python_tags(tmp_path: Path) -> None:
    path = tmp_path / "evil.yaml"
    path.write_text("learning: !!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(path)


def test_presets() -> None:
    assert preset("realtime").backbone.input_size == (224, 224)
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("fast")
