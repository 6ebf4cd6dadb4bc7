"""``import wvn`` works with no ROS, no MuJoCo, no rerun and no GPU."""

from __future__ import annotations

import subprocess
import sys

import yaml

from wvn.cli import main
from wvn.config import load_config_dict


def test_import_without_ros_mujoco_or_gpu() -> None:
    code = (
        "import sys\n"
        "for m in ('mujoco', 'rclpy', 'rclpy.node', 'rerun'):\n"
        "    sys.modules[m] = None  # any import of these now fails\n"
        "import torch\n"
        "torch.cuda.is_available = lambda: False\n"
        "import wvn\n"
        "from wvn import WVNPipeline\n"
        "import wvn.pipeline, wvn.replay, wvn.eval.bench, wvn.view, wvn.view.mcap_sink\n"
        "assert 'mujoco' not in [k for k, v in sys.modules.items() if v is not None]\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_wvn_config_prints_a_loadable_configuration(capsys) -> None:
    assert main(["config", "--preset", "realtime", "--set", "learning.fpr=0.3"]) == 0
    cfg = load_config_dict(yaml.safe_load(capsys.readouterr().out))
    assert cfg.learning.fpr == 0.3
    assert cfg.backbone.input_size == (224, 224)


def test_wvn_config_rejects_unknown_keys(capsys) -> None:
    assert main(["config", "--set", "learning.lrr=1"]) == 2
    assert "learning.lrr" in capsys.readouterr().err


def test_the_rerun_view_without_rerun_names_the_extra() -> None:
    code = (
        "import sys\n"
        "sys.modules['rerun'] = None\n"
        "from wvn.config import load_config_dict\n"
        "from wvn.errors import ConfigError\n"
        "from wvn.view import open_outputs\n"
        "try:\n"
        "    open_outputs(load_config_dict({'view': {'backend': 'rerun'}}), 'test')\n"
        "except ConfigError as exc:\n"
        "    print(exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert "rerun-sdk" in out.stdout and ".[view]" in out.stdout
