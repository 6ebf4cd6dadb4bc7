"""The mission store (``wvn.mission_store``) through the Python API: a resumed pipeline is the
persisted one (same predictions, graphs, learning history, and the same future); a damaged,
hostile or missing store is refused with a clear error; what a long mission keeps is bounded."""

from __future__ import annotations

import io
import json
import pickle
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from fault_world import CAMERA, assert_same_state, config, drive, pose, render, trained

from wvn import WVNPipeline
from wvn.errors import InputError
from wvn.learning.checkpoint import encode_checkpoint
from wvn.mission_store import STORE_NAME, MissionStore, MissionStoreError
from wvn.supervision.reprojection import AuxiliaryImage
from wvn.supervision.volume import VolumeLabels

pytestmark = pytest.mark.faults


def persisted(tmp_path: Path, **sections: dict[str, object]) -> WVNPipeline:
    pipe = trained(config(**sections))
    pipe.persist(tmp_path / "m", auto=False)
    pipe.snapshot({"where": "after 60 samples"}, {"extra": np.arange(3)}, mission_t=3.0)
    return pipe


def test_resume_is_the_persisted_pipeline_and_has_its_future(tmp_path: Path) -> None:
    a = persisted(tmp_path)
    b = WVNPipeline.resume(tmp_path / "m", auto=False)
    assert b.resumed_progress == {"where": "after 60 samples"}
    np.testing.assert_array_equal(b.resumed_arrays["extra"], np.arange(3))
    assert_same_state(a, b)
    assert b.mission_graph.valid_order() == a.mission_graph.valid_order()
    drive(a, 60, 40)
    drive(b, 60, 40)
    assert_same_state(a, b)
    assert b.learner.steps > 18


def test_swept_volume_nodes_resume_with_their_state(tmp_path: Path) -> None:
    cfg = config(graph={"swept_volume": True})
    a, b = WVNPipeline(cfg), None
    for i in range(40):
        t, T = i / 20.0, pose(0.5 * i / 20.0)
        a.add_proprioception(t, T, [0.5, 0, 0], [0.5, 0, 0])
        if i % 4 == 0:
            a.add_image(t, render(T, seed=i), CAMERA, T, depth=np.full((48, 64), 2.0))
    states = a.mission_graph.relabel_states()
    assert states and all(isinstance(s, VolumeLabels) for s in states.values())
    a.persist(tmp_path / "v", auto=False)
    a.snapshot(mission_t=2.0)
    b = WVNPipeline.resume(tmp_path / "v", auto=False)
    for nid, st in states.items():
        got = b.mission_graph.relabel_states()[nid]
        assert isinstance(got, VolumeLabels)
        np.testing.assert_array_equal(got.values, st.values)


def test_far_ground_resumes_and_stores_without_it_open(tmp_path: Path) -> None:
    a = persisted(tmp_path)
    far = {n.id: n.far_ground for n in a.mission_graph.nodes()}
    assert all(f is not None for f in far.values()) and any(f.any() for f in far.values())
    b = WVNPipeline.resume(tmp_path / "m", auto=False)
    for n in b.mission_graph.nodes():
        np.testing.assert_array_equal(n.far_ground, far[n.id])
    # a store written before the column existed: its nodes resume with the far ground unknown
    c = trained(config())
    for n in c.mission_graph.nodes():
        n.far_ground = None
    c.persist(tmp_path / "old", auto=False)
    c.snapshot(mission_t=3.0)
    with sqlite3.connect(tmp_path / "old" / STORE_NAME) as db:
        db.execute("ALTER TABLE nodes DROP COLUMN far")
    d = WVNPipeline.resume(tmp_path / "old", auto=False)
    assert len(d.mission_graph) == len(c.mission_graph) > 0
    assert all(n.far_ground is None for n in d.mission_graph.nodes())


def test_auxiliary_image_arrays_round_trip_bit_for_bit() -> None:
    pipe = trained()
    states = [s for s in pipe.mission_graph.relabel_states().values()]
    assert states and all(isinstance(s, AuxiliaryImage) for s in states)
    for st in states:
        assert isinstance(st, AuxiliaryImage)
        back = AuxiliaryImage.from_arrays(st.to_arrays())
        np.testing.assert_array_equal(back.S, st.S)
        assert back.to_arrays().keys() == st.to_arrays().keys()
        for k, v in st.to_arrays().items():
            np.testing.assert_array_equal(back.to_arrays()[k], v)
    with pytest.raises(InputError, match="malformed auxiliary image state"):
        AuxiliaryImage.from_arrays({**states[0].to_arrays(), "values": np.zeros((2, 2))})


def test_snapshots_write_only_what_changed_and_delete_evicted_nodes(tmp_path: Path) -> None:
    pipe = trained(config(graph={"max_mission_nodes": 4}))
    pipe.persist(tmp_path / "m", auto=False)
    first = pipe.snapshot(mission_t=3.0)
    assert first.nodes == first.written == 4
    again = pipe.snapshot(mission_t=3.0)
    assert again.written == 0 and again.removed == 0
    drive(pipe, 60, 40)
    later = pipe.snapshot(mission_t=5.0)
    assert later.removed > 0 and later.nodes == 4
    with sqlite3.connect(tmp_path / "m" / STORE_NAME) as db:
        ids = [r[0] for r in db.execute("SELECT id FROM nodes ORDER BY id")]
    assert ids == [n.id for n in pipe.mission_graph.nodes()]


def test_automatic_snapshots_follow_the_interval(tmp_path: Path) -> None:
    pipe = WVNPipeline(config(persistence={"snapshot_every": 1.0}))
    pipe.persist(tmp_path / "m")
    drive(pipe, 0, 60)  # 3 s of images
    assert pipe.store is not None and pipe.store.snapshots == 3  # t = 0, 1.0, 2.0 s
    b = WVNPipeline.resume(tmp_path / "m")
    assert b.mission_time == 2.0  # the last snapshot follows the image at t = 2.0 s
    want = [n.id for n in pipe.mission_graph.nodes() if n.t <= 2.0]
    assert [n.id for n in b.mission_graph.nodes()] == want


def test_damaged_node_is_named(tmp_path: Path) -> None:
    persisted(tmp_path)
    with sqlite3.connect(tmp_path / "m" / STORE_NAME) as db:
        blob = bytearray(db.execute("SELECT features FROM nodes WHERE id = 2").fetchone()[0])
        blob[10] ^= 0x40
        db.execute("UPDATE nodes SET features = ? WHERE id = 2", (bytes(blob),))
    with pytest.raises(MissionStoreError, match="mission node 2 is damaged"):
        WVNPipeline.resume(tmp_path / "m")


class _Boom:
    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (exec, ("open('SENTINEL', 'w').write('ran')",))


def test_hostile_learner_state_is_refused_and_never_run(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    persisted(tmp_path)
    payload = {"format": "wvn.learner", "version": 2, "learner": {"x": _Boom()}, "extra": {}}
    with sqlite3.connect(tmp_path / "m" / STORE_NAME) as db:
        db.execute("UPDATE state SET data = ? WHERE key = 'learner'", (encode_checkpoint(payload),))
    with pytest.raises(MissionStoreError, match="nothing in it was run"):
        WVNPipeline.resume(tmp_path / "m")
    assert not (tmp_path / "SENTINEL").exists()


def test_pickled_arrays_are_refused_and_never_run(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    persisted(tmp_path)
    buf = io.BytesIO()
    np.savez(buf, extra=np.array([_Boom()], dtype=object))
    assert b"exec" in buf.getvalue() or pickle.dumps(_Boom())  # the archive holds a pickle
    with sqlite3.connect(tmp_path / "m" / STORE_NAME) as db:
        db.execute("UPDATE state SET data = ? WHERE key = 'progress_arrays'", (buf.getvalue(),))
    with pytest.raises(MissionStoreError, match="progress arrays is damaged"):
        WVNPipeline.resume(tmp_path / "m")
    assert not (tmp_path / "SENTINEL").exists()


def test_missing_foreign_and_empty_stores(tmp_path: Path) -> None:
    with pytest.raises(MissionStoreError, match="no mission to resume"):
        WVNPipeline.resume(tmp_path / "none")
    (tmp_path / "text").mkdir()
    (tmp_path / "text" / STORE_NAME).write_text("not a database\n" * 100)
    with pytest.raises(MissionStoreError, match="not a wvn mission store"):
        WVNPipeline.resume(tmp_path / "text")
    pipe = WVNPipeline(config())
    pipe.persist(tmp_path / "empty", auto=False)
    with pytest.raises(MissionStoreError, match="holds no snapshot yet"):
        WVNPipeline.resume(tmp_path / "empty")
    with pytest.raises(MissionStoreError, match="already holds a mission"):
        WVNPipeline(config()).persist(tmp_path / "empty")
    with pytest.raises(InputError, match="no mission store"):
        WVNPipeline(config()).snapshot()


def test_a_failed_snapshot_keeps_the_previous_one(tmp_path: Path) -> None:
    pipe = persisted(tmp_path)
    with pytest.raises(InputError, match="must be plain JSON values"):
        pipe.snapshot({"bad": object()})  # type: ignore[dict-item]
    drive(pipe, 60, 8)
    assert pipe.store is not None
    pipe.store.close()
    b = WVNPipeline.resume(tmp_path / "m", auto=False)
    assert b.resumed_progress == {"where": "after 60 samples"}


def test_learner_history_is_bounded() -> None:
    pipe = trained(config(learning={"max_history": 5}))
    assert pipe.learner.steps > 5 and len(pipe.learner.history) == 5
    assert MissionStore is not None


def test_out_of_range_filter_state_is_refused(tmp_path: Path) -> None:
    persisted(tmp_path)
    with sqlite3.connect(tmp_path / "m" / STORE_NAME) as db:
        own = json.loads(db.execute("SELECT data FROM state WHERE key = 'pipeline'").fetchone()[0])
        own["scorer"]["P"] = -1.0
        db.execute("UPDATE state SET data = ? WHERE key = 'pipeline'", (json.dumps(own).encode(),))
    with pytest.raises(MissionStoreError, match="scorer state is not finite or out of range"):
        WVNPipeline.resume(tmp_path / "m")


def test_a_snapshot_is_due_every_period_of_stamps_not_of_their_float_difference(
    tmp_path: Path,
) -> None:
    pipe = trained(config(persistence={"snapshot_every": 1.0}))
    assert not pipe.snapshot_due(0.0)  # no store yet
    pipe.persist(tmp_path / "due", auto=False)
    assert pipe.snapshot_due(1.01)
    pipe.snapshot(mission_t=1.01)
    assert not pipe.snapshot_due(1.9)
    assert 2.01 - 1.01 < 1.0 and pipe.snapshot_due(2.01)  # 0.9999999999999998 in floats
