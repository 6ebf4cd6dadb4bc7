"""Faulty configurations: unknown, mistyped and out-of-range keys, through the Python API,
YAML files and ``wvn run --set``. Each is a ConfigError naming the dotted key; the CLI exits 2
with the message and no traceback, before any log is read."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from fault_world import PROBE, config, trained

from wvn.cli import main
from wvn.config import load_config, load_config_dict
from wvn.errors import ConfigError, InputError

pytestmark = pytest.mark.faults

BAD = {
    "unknown_section": ({"learnin": {"lr": 1e-3}}, r"unknown configuration key\(s\): learnin"),
    "unknown_key": ({"learning": {"lerning_rate": 1e-3}}, r"learning\.lerning_rate"),
    "unknown_limit": ({"limits": {"max_sped": 3}}, r"limits\.max_sped"),
    "string_for_float": ({"learning": {"lr": "fast"}}, r"learning\.lr must be a number"),
    "float_for_int": (
        {"learning": {"batch_size": 2.5}},
        r"learning\.batch_size must be an integer",
    ),
    "bool_for_int": ({"segmentation": {"n_segments": True}}, r"must be an integer, got True"),
    "list_for_bool": ({"graph": {"keep_images": [1]}}, r"graph\.keep_images must be true or false"),
    "scalar_for_section": ({"graph": 3}, r"graph must be a mapping"),
    "bad_choice": ({"backbone": {"name": "resnet"}}, r"backbone\.name must be one of"),
    "wrong_tuple_length": ({"backbone": {"input_size": [48]}}, r"input_size must have 2 values"),
    "negative_lr": ({"learning": {"lr": -1.0}}, r"learning\.lr must be > 0"),
    "infinite_lr": ({"learning": {"lr": float("inf")}}, r"learning\.lr must be a finite number"),
    "nan_threshold": ({"learning": {"fixed_threshold": float("nan")}}, r"must be a finite number"),
    "zero_max_speed": ({"limits": {"max_speed": 0}}, r"limits\.max_speed must be > 0, got 0"),
    "negative_pixels": ({"limits": {"max_image_pixels": -5}}, r"limits\.max_image_pixels must"),
    "tiny_input": ({"backbone": {"input_size": [8, 8]}}, r"at least 32x32"),
    "fpr_out_of_range": ({"learning": {"fpr": 1.5}}, r"learning\.fpr must lie in \(0, 1\)"),
    "jpeg_quality": ({"graph": {"jpeg_quality": 500}}, r"graph\.jpeg_quality must lie in"),
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_config_is_a_config_error_naming_the_key(kind: str) -> None:
    data, message = BAD[kind]
    with pytest.raises(ConfigError, match=message):
        load_config_dict(data)


def test_bad_yaml_files(tmp_path: Path) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("learning: {lr: [\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml is not valid YAML"):
        load_config(broken)
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"list\.yaml must contain a mapping"):
        load_config(listed)
    with pytest.raises(ConfigError, match=r"configuration file not found: .*absent\.yaml"):
        load_config(tmp_path / "absent.yaml")
    inf = tmp_path / "inf.yaml"
    inf.write_text("limits:\n  max_speed: .inf\n")
    with pytest.raises(ConfigError, match=r"limits\.max_speed must be a finite number"):
        load_config(inf)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("limits.max_speed=-1", r"limits\.max_speed must be > 0"),
        ("learning.lr=abc", r"learning\.lr must be a number, got 'abc'"),
        ("nosuch.key=1", r"unknown configuration key\(s\): nosuch"),
        ("learning.lr", r"--set expects section\.key=value"),
    ],
)
def test_wvn_run_with_a_bad_override_exits_2_before_reading(tmp_path, capsys, override, message):
    code = main(["run", str(tmp_path / "no_log"), "--out", str(tmp_path / "o"), "--set", override])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert err.startswith("wvn: error: ")
    assert re.search(message, err)
    assert not (tmp_path / "o").exists()


def test_limits_are_applied_from_the_config() -> None:
    """A robot configured for 0.4 m/s gets its 0.5 m/s walk refused; the default takes it."""
    with pytest.raises(InputError, match=r"v_measured is beyond limits\.max_speed=0\.4 m/s"):
        trained(config(limits={"max_speed": 0.4}))
    assert trained().predict(PROBE).traversability.shape == PROBE.shape[:2]
