"""A tiny analytic world and the helpers the fault suite shares.

A flat ground with a brown, speckled path (|y| < 0.6 m) in green grass and a red wall far ahead;
the robot walks along the path. Everything is seeded, so two pipelines fed the same inputs hold
the same state: a pipeline that received a bad input is compared with a twin that did not.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from wvn import CameraInfo, WVNConfig, WVNPipeline
from wvn.config import TopicsConfig, config_to_dict, load_config_dict
from wvn.io import messages as m

H, W = 48, 64
RATE = 20.0
SPEED = 0.5
IMAGE_EVERY = 4
T_BASE_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.3], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)
CAMERA = CameraInfo.from_fov(H, W, 90.0, T_BASE_CAM)


def config(**sections: dict[str, Any]) -> WVNConfig:
    """The cheapest configuration that learns in this world (classical features, small images)."""
    base: dict[str, Any] = {
        "backbone": {"name": "classical", "input_size": [H, W]},
        "segmentation": {"n_segments": 30},
        "graph": {"n_sup": 30, "d_sup": 0.1, "d_mis": 0.3},
        "robot": {"length": 0.8, "width": 0.5},
        "learning": {"hidden": [64, 16], "dropout": 0.0, "batch_size": 4},
        "replay": {"steps_per_image": 3, "overlay_every": 0},
    }
    for k, v in sections.items():
        base.setdefault(k, {}).update(v)
    return load_config_dict(base)


def pose(x: float, y: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[0, 3], T[1, 3] = x, y
    return T


def render(T_world_base: np.ndarray, seed: int = 0) -> np.ndarray:
    """The RGB image seen from ``T_world_base``."""
    rng = np.random.default_rng(seed)
    T_wc = T_world_base @ T_BASE_CAM
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    K = CAMERA.K
    rays = (
        np.stack(
            [(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(u)], -1
        )
        @ T_wc[:3, :3].T
    )
    origin = T_wc[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -origin[2] / rays[..., 2]
    ground = (s > 0) & (s < 12.0)
    hit = origin + s[..., None] * rays
    img = np.zeros((H, W, 3))
    img[...] = (170, 40, 40)
    img[ground] = (60, 150, 50)
    img[ground & (np.abs(hit[..., 1]) < 0.6)] = (150, 110, 70)
    img += rng.normal(0, 12, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


PROBE = render(pose(1.0), seed=999)
"""The image every comparison predicts."""


def sample(i: int) -> tuple[float, np.ndarray]:
    """Time and pose of the ``i``-th proprioceptive sample of the walk."""
    t = i / RATE
    return t, pose(SPEED * t)


def drive(pipe: WVNPipeline, start: int, n: int, train: int = 3) -> None:
    """Feed samples ``start .. start + n - 1`` of the walk (an image every ``IMAGE_EVERY``)."""
    for i in range(start, start + n):
        t, T = sample(i)
        pipe.add_proprioception(t, T, [SPEED, 0, 0], [SPEED, 0, 0])
        if i % IMAGE_EVERY == 0:
            pipe.add_image(t, render(T, seed=i), CAMERA, T)
            pipe.train(train)


def trained(cfg: WVNConfig | None = None, n: int = 60) -> WVNPipeline:
    pipe = WVNPipeline(cfg or config())
    drive(pipe, 0, n)
    return pipe


@dataclass(frozen=True)
class Snapshot:
    """What a pipeline predicts on :data:`PROBE` and what it has stored and learned."""

    traversability: np.ndarray
    confidence: np.ndarray
    threshold: float
    mission_nodes: int
    supervision_nodes: int
    steps: int
    history: tuple[float, ...]
    score: float


def snapshot(pipe: WVNPipeline) -> Snapshot:
    pred = pipe.predict(PROBE)
    return Snapshot(
        traversability=pred.traversability,
        confidence=pred.confidence,
        threshold=pred.threshold,
        mission_nodes=len(pipe.mission_graph),
        supervision_nodes=len(pipe.supervision_graph),
        steps=pipe.learner.steps,
        history=tuple(pipe.learner.history),
        score=pipe.scorer.score,
    )


def assert_same(a: Snapshot, b: Snapshot) -> None:
    assert np.isfinite(a.traversability).all() and np.isfinite(a.confidence).all()
    np.testing.assert_array_equal(a.traversability, b.traversability)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    assert (a.threshold, a.mission_nodes, a.supervision_nodes, a.steps, a.score) == (
        b.threshold, b.mission_nodes, b.supervision_nodes, b.steps, b.score
    )  # fmt: skip
    assert a.history == b.history


def assert_same_state(a: WVNPipeline, b: WVNPipeline) -> None:
    """Same predictions, graphs and learning history."""
    assert_same(snapshot(a), snapshot(b))


_REFERENCE: dict[str, tuple[Snapshot, Snapshot]] = {}


def reference(cfg: WVNConfig) -> tuple[Snapshot, Snapshot]:
    """Snapshots of a twin that got only good inputs: after the 60 samples of :func:`trained`,
    and after 20 more (computed once per configuration)."""
    key = json.dumps(config_to_dict(cfg), sort_keys=True)
    if key not in _REFERENCE:
        twin = trained(cfg)
        before = snapshot(twin)
        drive(twin, 60, 20)
        _REFERENCE[key] = (before, snapshot(twin))
    return _REFERENCE[key]


def assert_unharmed(pipe: WVNPipeline) -> None:
    """``pipe``, trained by :func:`trained` and then given bad inputs, equals a twin that got
    none, and goes on predicting and learning exactly as that twin did on the same inputs."""
    before, after = reference(pipe.cfg)
    assert_same(snapshot(pipe), before)
    drive(pipe, 60, 20)
    assert pipe.learner.steps > before.steps, "learning did not continue"
    assert len(pipe.mission_graph) > before.mission_nodes, "no mission node after the bad input"
    assert_same(snapshot(pipe), after)


# ------------------------------------------------------------------------------------- bags
Message = tuple[float, str, str, Any]
"""``(log time s, topic, msgtype, message)``."""

TS = get_typestore(Stores.ROS2_JAZZY)


def walk_messages(topics: TopicsConfig, n: int = 60) -> list[Message]:
    """The messages of a walk, in log-time order, each logged at its header stamp."""
    out: list[Message] = []

    def add(t: float, role: str, msgtype: str, msg: Any) -> None:
        out.append((t, getattr(topics, role), m.MSGTYPES[msgtype], msg))

    add(0.0, "tf_static", "tf_static",
        m.tf_message(TS, 0.0, topics.base_frame, topics.camera_frame, T_BASE_CAM))  # fmt: skip
    twist = [SPEED, 0, 0, 0, 0, 0]
    for i in range(n):
        t, T = sample(i)
        t += 0.01
        add(t, "command", "command", m.twist_stamped_msg(TS, t, twist, topics.base_frame))
        add(t, "odometry", "odometry",
            m.odometry_msg(TS, t, T, twist, topics.world_frame, topics.base_frame))  # fmt: skip
        if i % IMAGE_EVERY == 0:
            add(t, "camera_info", "camera_info",
                m.camera_info_msg(TS, t, CAMERA.K, H, W, topics.camera_frame))  # fmt: skip
            image = render(T, seed=i)
            add(t, "image", "compressed_image",
                m.compressed_image_msg(TS, t, image, topics.camera_frame, "png", 90))  # fmt: skip
    return out


def write_bag(path: Path, messages: Iterable[Message]) -> Path:
    """Write ``messages`` in the given order as a ROS 2 MCAP bag (rosbags' writer)."""
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns: dict[str, Any] = {}
    try:
        for log_t, topic, msgtype, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=TS)
            writer.write(conns[topic], m.seconds_to_ns(log_t), TS.serialize_cdr(msg, msgtype))
    finally:
        writer.close()
    return path
