"""A recorded simulated run reads back as a ROS 2 bag with every topic and the right counts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

from wvn.config import SimConfig, WVNConfig
from wvn.io.bag import log_summary, read_log
from wvn.io.errors import LogError
from wvn.sim import (
    SimRecorder,
    WorldObject,
    build_world,
    gt_to_mono8,
    record_demonstration,
    sim_camera,
)

pytestmark = pytest.mark.sim

CFG = WVNConfig(
    sim=SimConfig(
        texture_size=128,
        image_height=40,
        image_width=48,
        n_held_out=0,
        camera_rate=2.0,
        control_rate=10.0,
    )
)


def test_recorded_bag_reads_back_with_every_topic(tmp_path: Path) -> None:
    world = build_world("flat", 0, CFG.sim, extra_objects=[WorldObject("tree", 6.0, 2.0, 0.2)])
    counts = record_demonstration(tmp_path / "run", world, CFG, duration=3.0)
    tp = CFG.topics
    expected = {
        tp.odometry: 30,
        tp.command: 30,
        tp.image: 6,
        tp.camera_info: 6,
        tp.ground_truth: 6,
        tp.tf_static: 1,
    }
    assert counts == expected
    assert log_summary(tmp_path / "run", tp) == expected
    events = list(read_log(tmp_path / "run", tp))
    kinds: dict[str, int] = {}
    for e in events:
        kinds[type(e).__name__] = kinds.get(type(e).__name__, 0) + 1
    assert kinds == {
        "OdometryEvent": 30,
        "CommandEvent": 30,
        "ImageEvent": 6,
        "CameraInfoEvent": 6,
        "GroundTruthEvent": 6,
        "TransformEvent": 1,
    }
    image = next(e for e in events if type(e).__name__ == "ImageEvent")
    assert image.image.shape == (40, 48, 3)
    info = next(e for e in events if type(e).__name__ == "CameraInfoEvent")
    assert np.allclose(info.K, sim_camera(CFG.sim).K)
    tf = next(e for e in events if type(e).__name__ == "TransformEvent")
    assert (tf.parent, tf.child) == (tp.base_frame, tp.camera_frame)
    assert np.allclose(tf.T, sim_camera(CFG.sim).T_base_cam)
    masks = [e.mask for e in events if type(e).__name__ == "GroundTruthEvent"]
    assert set(np.unique(np.stack(masks))) <= {0, 128, 255}
    assert (masks[0] == 128).any() and (masks[0] == 255).any()  # sky and meadow
    commands = [e.twist for e in events if type(e).__name__ == "CommandEvent"]
    assert commands[0][0] == pytest.approx(CFG.sim.demo_speed, abs=0.3)
    assert all(c[2] == c[3] == c[4] == 0.0 for c in commands)


def test_gt_to_mono8_and_existing_path(tmp_path: Path) -> None:
    gt = np.array([[1, 0, 255]], dtype=np.uint8)
    assert gt_to_mono8(gt).tolist() == [[255, 0, 128]]
    (tmp_path / "taken").mkdir()
    with pytest.raises(LogError, match="exists already"):
        SimRecorder(tmp_path / "taken", CFG, sim_camera(CFG.sim))
