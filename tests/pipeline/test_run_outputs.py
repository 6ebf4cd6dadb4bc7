"""`wvn run --mcap` and `--view rerun --view-rrd`: the outputs written as an MCAP bag and as a
rerun recording, read back (docs/VIEW.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from test_pipeline import CAMERA, small_config
from test_replay import record

from wvn.cli import main
from wvn.config import config_to_dict
from wvn.io.messages import ns_to_seconds

TS = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, int]:
    """A 2 m walk (the analytic world), its configuration file, and its number of images."""
    d = tmp_path_factory.mktemp("walk")
    cfg = small_config(replay={"overlay_every": 0, "steps_per_image": 5})
    cfg_path = d / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(config_to_dict(cfg)))
    return d / "bag", cfg_path, record(d / "bag", cfg, distance=2.0)


def run(walk: tuple[Path, Path, int], out: Path, *extra: str) -> dict:
    log, cfg_path, _ = walk
    args = ["run", str(log), "--out", str(out), "--config", str(cfg_path), "--quiet"]
    assert main([*args, *extra]) == 0
    return json.loads((out / "metrics.json").read_text())


def read_bag(path: Path) -> dict[str, list[tuple[float, str, object]]]:
    """Topic -> [(log time s, message type, message)] of a bag."""
    out: dict[str, list[tuple[float, str, object]]] = {}
    with AnyReader([path], default_typestore=TS) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            out.setdefault(conn.topic, []).append((ns_to_seconds(t), conn.msgtype, msg))
    return out


def image_stamps(log: Path, topic: str) -> list[float]:
    with AnyReader([log], default_typestore=TS) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [
            ns_to_seconds(t) for _, t, _ in reader.messages(connections=conns)
        ]  # the writer stamps header and log time alike


def stamp(msg: object) -> float:
    s = msg.header.stamp  # type: ignore[attr-defined]
    return s.sec + s.nanosec * 1e-9


def test_mcap_holds_every_prediction_and_the_graphs(
    walk: tuple[Path, Path, int], tmp_path: Path
) -> None:
    metrics = run(walk, tmp_path / "out", "--mcap")
    bag_dir = tmp_path / "out" / "outputs"
    assert (bag_dir / "metadata.yaml").is_file()
    (mcap,) = bag_dir.glob("*.mcap")
    assert mcap.read_bytes()[:8] == b"\x89MCAP0\r\n"  # the file Foxglove opens
    bag = read_bag(bag_dir)
    topics = small_config().topics
    inputs = image_stamps(walk[0], topics.image)
    assert metrics["images"] == walk[2] == len(inputs)
    for name, encoding in ((topics.traversability, "32FC1"), (topics.confidence, "32FC1"),
                           (topics.mask, "mono8"), (topics.overlay, "rgb8")):  # fmt: skip
        msgs = bag[name]
        assert [m[1] for m in msgs] == ["sensor_msgs/msg/Image"] * len(inputs)
        assert [round(stamp(m[2]), 6) for m in msgs] == [round(t, 6) for t in inputs]
        assert {(m[2].encoding, m[2].height, m[2].width) for m in msgs} == {
            (encoding, CAMERA.height, CAMERA.width)
        }
    last = bag[topics.traversability][-1][2]
    trav = np.frombuffer(bytes(last.data), "<f4").reshape(last.height, last.width)
    mask = bag[topics.mask][-1][2]
    binary = np.frombuffer(bytes(mask.data), np.uint8).reshape(mask.height, mask.width)
    assert np.all((trav >= 0) & (trav <= 1)) and set(np.unique(binary)) <= {0, 255}
    assert (trav[binary == 255] >= metrics["threshold"] - 1e-6).all()
    assert len(bag[topics.score]) == metrics["odometry_samples"]
    missions = bag[topics.mission_path]
    assert 2 <= len(missions) <= len(inputs)  # every topics.publish_period s of log time
    assert len(missions[-1][2].poses) <= metrics["mission_nodes"]
    assert missions[-1][2].header.frame_id == topics.world_frame
    sup = bag[topics.supervision_path][-1][2]
    marker = bag[topics.footprints][-1][2].markers[0]
    assert len(sup.poses) >= 2 and len(marker.points) == 6 * (2 * len(sup.poses) - 1)


def test_a_second_mcap_never_overwrites_the_first(
    walk: tuple[Path, Path, int], tmp_path: Path
) -> None:
    from wvn.replay import _open_outputs

    out = tmp_path / "out"
    (out / "outputs").mkdir(parents=True)
    cfg = small_config(view={"mcap": True})
    outputs = _open_outputs(cfg, None, out)
    outputs.close()
    assert (out / "outputs_2" / "metadata.yaml").is_file()


def test_rerun_recording_of_a_run(walk: tuple[Path, Path, int], tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason="rerun-sdk absent: pip install -e '.[view]'")
    from rerun.chunk import RrdReader

    from wvn.view.rerun_sink import TIMELINE, entity_paths

    rrd = tmp_path / "view.rrd"
    metrics = run(walk, tmp_path / "out", "--view", "rerun", "--view-rrd", str(rrd))
    assert not (tmp_path / "out" / "outputs").exists()  # no --mcap
    store = RrdReader(rrd).stream().collect()
    rows: dict[str, int] = {}
    times: dict[str, list[int]] = {}
    for chunk in store.stream():
        path = chunk.entity_path.lstrip("/")
        rows[path] = rows.get(path, 0) + chunk.num_rows
        if TIMELINE in chunk.timeline_names:
            batch = chunk.to_record_batch()
            times.setdefault(path, []).extend(batch.column(TIMELINE).cast("int64").to_pylist())
    assert set(entity_paths(1, local_map=False)) <= set(rows)
    assert "world/local_map" not in rows  # wvn run builds no map
    n = metrics["images"]
    for path in ("camera0/traversability", "camera0/confidence", "camera0/mask",
                 "camera0/overlay", "world/camera0/image"):  # fmt: skip
        assert rows[path] == n, path
    inputs = image_stamps(walk[0], small_config().topics.image)
    ns = sorted(times["camera0/traversability"])
    assert ns == [round(t * 1e9) for t in inputs]  # the timeline is the images' log time
    assert rows["plots/score"] == metrics["odometry_samples"]
    assert 2 <= rows["world/mission_graph"] <= n


def test_graphs_are_sent_every_period_of_mission_time() -> None:
    from wvn.view import Outputs

    class Count:
        def __init__(self) -> None:
            self.n = 0

        def close(self) -> None:
            pass

    out = Outputs(sinks=[Count()], graph_period=1.0)  # type: ignore[list-item]
    due = [t for t in np.arange(0.0, 10.0, 0.1) if out.graphs_due(float(t))]
    assert np.allclose(due, np.arange(0.0, 10.0, 1.0))  # 0.1 steps add up to 0.9999...
    assert not Outputs().graphs_due(0.0)  # no sink: never due


def test_a_live_view_without_a_viewer_does_not_fail_the_run(
    walk: tuple[Path, Path, int], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    pytest.importorskip("rerun", reason="rerun-sdk absent: pip install -e '.[view]'")
    import socket

    with socket.socket() as s:  # a free loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    metrics = run(walk, tmp_path / "out", "--view", "rerun", "--set", f"view.url={url}")
    assert metrics["images"] == walk[2]
    assert "rerun view" in caplog.text and "dropped" in caplog.text
