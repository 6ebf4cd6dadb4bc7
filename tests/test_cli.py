"""The command line's own surface: `wvn config` (commented YAML, --check), the precedence of
--preset / --config / --set, `wvn --version`, and help text for every option."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest
import yaml

from wvn import __version__
from wvn.cli import EXIT_ERROR, build_parser, main, parse_overrides
from wvn.config import WVNConfig, load_config_dict
from wvn.config_doc import commented_yaml, field_docs


def _printed_config(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[str, WVNConfig]:
    assert main(["config", *args]) == 0
    text = capsys.readouterr().out
    return text, load_config_dict(yaml.safe_load(text))


def test_commented_config_loads_back_to_the_same_config(capsys) -> None:
    _, cfg = _printed_config(capsys)
    assert cfg == WVNConfig()
    sets = ["--set", "learning.fpr=0.3", "--set", "camera.T_base_cam=" + str([0.5] * 16)]
    text2, cfg2 = _printed_config(capsys, "--preset", "realtime", *sets, "--set", "topics.image=")
    assert cfg2 != cfg
    assert (cfg2.learning.fpr, cfg2.topics.image, cfg2.backbone.input_size) == (0.3, "", (224, 224))
    assert cfg2.camera.T_base_cam == (0.5,) * 16
    # what a user saves is what they get: the text round-trips through a file and --config
    assert commented_yaml(cfg2) == text2


def test_every_key_is_commented_and_matrices_are_rows(capsys) -> None:
    text, _ = _printed_config(capsys)
    lines = text.splitlines()
    keys = [i for i, line in enumerate(lines) if line.startswith("  ") and ":" in line]
    assert len(keys) > 100
    for i in keys:
        if lines[i].lstrip().startswith(("#", "-")) or lines[i].startswith("    "):
            continue
        assert lines[i - 1].lstrip().startswith("#"), f"no comment above {lines[i]!r}"
    assert "  # Side of the square world, m." in lines
    start = lines.index("  T_base_cam: [0.0, 0.0, 1.0, 0.4,")
    assert lines[start + 1].split() == ["-1.0,", "0.0,", "0.0,", "0.0,"]
    assert lines[start + 3].strip() == "0.0, 0.0, 0.0, 1.0]"
    assert max(len(line) for line in lines) <= 100


def test_every_config_field_has_a_docstring() -> None:
    docs = field_docs()

    def walk(obj: object) -> None:
        cls = type(obj).__name__
        for f in dataclasses.fields(obj):  # type: ignore[arg-type]
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(value)
            else:
                assert docs[cls].get(f.name), f"{cls}.{f.name} has no docstring"

    walk(WVNConfig())


def test_config_check(tmp_path: Path, capsys) -> None:
    good = tmp_path / "good.yaml"
    assert main(["config", "--preset", "realtime"]) == 0
    good.write_text(capsys.readouterr().out)
    assert main(["config", "--check", str(good)]) == 0
    assert "valid" in capsys.readouterr().out
    cases = {
        "learning:\n  lrr: 1\n": "learning.lrr",
        "learning:\n  fpr: 2.0\n": "learning.fpr",
        "topics:\n  image:\n": "topics.image must be a string, got None (write '' for",
        "backbone: [1, 2\n": "not valid YAML",
    }
    for i, (body, message) in enumerate(cases.items()):
        bad = tmp_path / f"bad{i}.yaml"
        bad.write_text(body)
        assert main(["config", "--check", str(bad)]) == EXIT_ERROR
        err = capsys.readouterr().err
        assert message in err and str(bad) in err
    assert main(["config", "--check", str(tmp_path / "absent.yaml")]) == EXIT_ERROR
    assert "not found" in capsys.readouterr().err


def test_precedence_preset_then_config_then_set(tmp_path: Path, capsys) -> None:
    file = tmp_path / "robot.yaml"
    file.write_text("backbone:\n  name: efficientnet_lite1\nlearning:\n  lr: 0.002\n")
    base = ["--preset", "realtime", "--config", str(file)]
    _, cfg = _printed_config(capsys, *base)
    assert cfg.backbone.name == "efficientnet_lite1"  # the file overrides the preset's key ...
    assert cfg.backbone.input_size == (224, 224)  # ... and keeps the preset's others
    assert cfg.runtime.graph_interaction == "background"
    assert cfg.learning.lr == 0.002
    sets = [
        "--set",
        "backbone.name=classical",
        "--set",
        "learning.lr=0.01",
        "--set",
        "learning.lr=0.02",
    ]
    _, cfg = _printed_config(capsys, *base, *sets)
    assert (cfg.backbone.name, cfg.learning.lr) == ("classical", 0.02)  # --set last, in order
    assert cfg.backbone.input_size == (224, 224)


def test_set_values() -> None:
    assert parse_overrides(["topics.image=", "backbone.weights=null", "a.b=[1, 2]"]) == {
        "topics": {"image": ""},
        "backbone": {"weights": None},
        "a": {"b": [1, 2]},
    }
    for bad in ("learning.lr", "=1", "learning..lr=1"):
        with pytest.raises(ValueError, match=r"section\.key=value"):
            parse_overrides([bad])


def test_version(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"wvn {__version__}"


def test_every_option_of_every_command_has_help() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == {"demo", "nav", "record", "run", "bench", "config", "eval"}
    for action in parser._actions:  # wvn's own: -h, --version
        if action is not sub:
            assert action.help and action.help != argparse.SUPPRESS, action.dest
    for choice in sub._choices_actions:  # each command is described in `wvn --help`
        assert choice.help, choice.dest
    for name, p in sub.choices.items():
        for action in p._actions:
            assert action.help and action.help != argparse.SUPPRESS, (name, action.dest)
        if name != "config":  # every long command can be silenced
            assert "--quiet" in p.format_help(), name
