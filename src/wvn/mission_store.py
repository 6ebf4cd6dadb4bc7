"""Mission persistence: a running mission in a crash-safe store, one snapshot at a time.

A :class:`MissionStore` is one SQLite database, ``DIR/mission.db``, in write-ahead-log mode
(SQLite ships with Python; a transaction is atomic and survives a killed process, and with
``persistence.durable`` a power loss). Each :meth:`MissionStore.save` is one transaction that
holds everything needed to continue the mission exactly where it was:

* ``nodes``: one row per mission node (time, poses, intrinsics, float16 features, labels, the
  segmentation while it can still be relabelled, the JPEG), each with a BLAKE2b digest of its
  bytes. Only the nodes added or changed since the last snapshot are written, and evicted ones
  deleted, so a snapshot costs what changed, not the whole mission.
* ``relabel``: the relabelling state (auxiliary image ``S`` or swept-volume scores) of the few
  nodes still in reprojection range, rewritten each snapshot.
* ``state``: the learner (model, optimiser, confidence statistics, threshold, step count, loss
  history, sampling state) as checkpoint bytes (:mod:`wvn.learning.checkpoint`: SHA-256, finite
  values, ``weights_only`` parsing), the pipeline's own state (score filter, supervision graph,
  clock, feature statistics, counters), the mission graph's sampling order, and the caller's
  progress (for ``wvn run``: the position in the log and its counters).
* ``snapshots``: when each snapshot was taken and what it cost (the last 100).

Loading runs no code from the file: arrays are raw bytes of a fixed dtype, ``.npz`` archives read
with ``allow_pickle=False``, JSON, and the checkpoint's ``weights_only`` load. A crash between
snapshots loses at most the mission time since the last one.

Example:
    >>> pipe.persist("out/mission")                    # doctest: +SKIP
    >>> ...  # the process is killed
    >>> pipe = WVNPipeline.resume("out/mission")       # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import io
import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import NDArray

from wvn.config import WVNConfig, config_to_dict, load_config_dict
from wvn.errors import CheckpointError, ConfigError, InputError, WVNError
from wvn.graphs.mission_graph import MissionNode, RelabelState
from wvn.learning.checkpoint import decode_checkpoint, encode_checkpoint, learner_payload
from wvn.supervision.reprojection import AuxiliaryImage
from wvn.supervision.volume import VolumeLabels

if TYPE_CHECKING:
    from wvn.pipeline import WVNPipeline

__all__ = ["STORE_NAME", "MissionStore", "MissionStoreError", "SnapshotInfo", "has_mission"]

STORE_NAME = "mission.db"
"""File name of the store inside a mission folder."""
_FORMAT = "wvn.mission"
_VERSION = 1
_KEEP_SNAPSHOTS = 100
"""Rows of the ``snapshots`` table kept (the newest)."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS nodes (
    id INTEGER PRIMARY KEY, rev INTEGER NOT NULL, t REAL NOT NULL, n INTEGER NOT NULL,
    e INTEGER NOT NULL, geometry BLOB NOT NULL, features BLOB NOT NULL, labels BLOB NOT NULL,
    seg_h INTEGER, seg_w INTEGER, seg_dtype TEXT, segments BLOB, image BLOB,
    digest BLOB NOT NULL, far BLOB);
CREATE TABLE IF NOT EXISTS relabel (id INTEGER PRIMARY KEY, kind TEXT NOT NULL, data BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS state (key TEXT PRIMARY KEY, data BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS snapshots (
    seq INTEGER PRIMARY KEY, mission_t REAL, wall REAL NOT NULL, nodes INTEGER NOT NULL,
    written INTEGER NOT NULL, removed INTEGER NOT NULL, bytes INTEGER NOT NULL,
    seconds REAL NOT NULL);
"""

_NODE_COLUMNS = (
    "id, rev, t, n, e, geometry, features, labels, seg_h, seg_w, seg_dtype, segments, image, "
    "digest, far"
)
"""Columns of ``nodes``; ``far`` (the node's ``far_ground``, one byte per segment, NULL when
unknown) was added on 2026-12-23: :meth:`MissionStore.open` adds it to older stores."""
_SEG_DTYPES = {"uint8": np.uint8, "uint16": np.uint16, "uint32": np.uint32}


class MissionStoreError(WVNError):
    """A mission store that cannot be created, written or read back (the message says which
    and why)."""


@dataclass(frozen=True)
class SnapshotInfo:
    """What one :meth:`MissionStore.save` wrote."""

    seq: int
    """Snapshot number in this store (1 for the first)."""
    mission_t: float | None
    """Mission time the snapshot belongs to, s (the caller's; ``None`` when not given)."""
    nodes: int
    """Mission nodes held by the snapshot."""
    written: int
    """Nodes written by this snapshot (added or changed since the previous one)."""
    removed: int
    """Evicted nodes deleted by this snapshot."""
    bytes: int
    """Bytes handed to SQLite (rows and state)."""
    seconds: float
    """Wall time of the snapshot, encoding and commit included (the ``snapshots`` table records
    it up to the commit's flush)."""


def has_mission(directory: str | Path) -> bool:
    """Whether ``directory`` holds a mission store."""
    return (Path(directory) / STORE_NAME).is_file()


# ---------------------------------------------------------------------------------- encoding
def _npz(arrays: dict[str, NDArray[Any]], compress: bool = False) -> bytes:
    buf = io.BytesIO()
    named: dict[str, Any] = dict(arrays)
    if compress:
        np.savez_compressed(buf, **named)
    else:
        np.savez(buf, **named)
    return buf.getvalue()


def _un_npz(data: bytes, what: str) -> dict[str, NDArray[Any]]:
    """Arrays of an ``.npz`` blob, read without pickle."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError) as exc:
        raise MissionStoreError(f"mission store: {what} is damaged: {exc}") from exc


def _digest(*parts: bytes | None) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for p in parts:
        h.update(len(p).to_bytes(8, "little") if p is not None else b"\xff" * 8)
        if p is not None:
            h.update(p)
    return h.digest()


def _node_row(node: MissionNode, rev: int) -> tuple[Any, ...]:
    """The ``nodes`` row of one mission node."""
    geometry = np.concatenate(
        [node.T_world_base.reshape(-1), node.T_world_cam.reshape(-1), node.K.reshape(-1)]
    ).astype(np.float64)
    n, e = node.features.shape
    feats = node.features.contiguous().numpy().tobytes()
    labels = node.labels.astype(np.float32).tobytes()
    seg = node.segments
    seg_bytes = None if seg is None else np.ascontiguousarray(seg).tobytes()
    seg_h, seg_w = (None, None) if seg is None else seg.shape
    seg_dtype = None if seg is None else str(seg.dtype)
    geo = geometry.tobytes()
    far = None if node.far_ground is None else node.far_ground.astype(np.uint8).tobytes()
    digest = _digest(geo, feats, labels, seg_bytes, node.image, *([far] if far else []))
    return (node.id, rev, node.t, n, e, geo, feats, labels, seg_h, seg_w, seg_dtype,
            seg_bytes, node.image, digest, far)  # fmt: skip


def _node_from_row(row: sqlite3.Row) -> MissionNode:
    """A mission node from its ``nodes`` row (digest and shapes checked)."""
    nid = row["id"]
    seg_bytes, image, far = row["segments"], row["image"], row["far"]
    parts = (row["geometry"], row["features"], row["labels"], seg_bytes, image)
    if _digest(*parts, *([far] if far else [])) != row["digest"]:
        raise MissionStoreError(f"mission store: mission node {nid} is damaged (digest mismatch)")
    try:
        n, e = int(row["n"]), int(row["e"])
        geo = np.frombuffer(row["geometry"], np.float64)
        feats = np.frombuffer(row["features"], np.float16).reshape(n, e).copy()
        labels = np.frombuffer(row["labels"], np.float32).copy()
        segments = None
        if seg_bytes is not None:
            dtype = _SEG_DTYPES[row["seg_dtype"]]
            segments = np.frombuffer(seg_bytes, dtype).reshape(row["seg_h"], row["seg_w"]).copy()
        return MissionNode(
            id=nid,
            t=row["t"],
            T_world_base=geo[:16].reshape(4, 4),
            T_world_cam=geo[16:32].reshape(4, 4),
            K=geo[32:41].reshape(3, 3),
            segments=segments,
            features=torch.from_numpy(feats),
            labels=labels,
            image=None if image is None else bytes(image),
            far_ground=None if far is None else np.frombuffer(far, np.uint8).astype(bool),
        )
    except (KeyError, ValueError, TypeError, InputError) as exc:
        raise MissionStoreError(f"mission store: mission node {nid} is malformed: {exc}") from exc


def _relabel_row(node_id: int, state: RelabelState) -> tuple[int, str, bytes]:
    if isinstance(state, AuxiliaryImage):
        return node_id, "footprint", _npz(state.to_arrays(), compress=True)
    if isinstance(state, VolumeLabels):
        return node_id, "volume", _npz(state.to_arrays(), compress=True)
    raise MissionStoreError(
        f"cannot persist the relabel state of mission node {node_id}: {type(state).__name__}"
    )


def _relabel_from_row(row: sqlite3.Row) -> RelabelState:
    arrays = _un_npz(row["data"], f"the relabel state of mission node {row['id']}")
    try:
        if row["kind"] == "footprint":
            return AuxiliaryImage.from_arrays(arrays)
        if row["kind"] == "volume":
            return VolumeLabels.from_arrays(arrays)
    except InputError as exc:
        raise MissionStoreError(f"mission store: mission node {row['id']}: {exc}") from exc
    raise MissionStoreError(f"mission store: unknown relabel state kind {row['kind']!r}")


# ---------------------------------------------------------------------------------- the store
class MissionStore:
    """The crash-safe store of one mission (see the module). Thread-safe.

    Use :meth:`create` for a new mission and :meth:`open` to continue one.
    """

    def __init__(self, path: Path, conn: sqlite3.Connection) -> None:
        self.path = path
        self._db = conn
        self._lock = threading.Lock()
        self._written: dict[int, int] = {
            int(r["id"]): int(r["rev"]) for r in conn.execute("SELECT id, rev FROM nodes")
        }
        row = conn.execute("SELECT MAX(seq) AS s FROM snapshots").fetchone()
        self._seq = int(row["s"] or 0)

    # --- opening --------------------------------------------------------------------------------
    @staticmethod
    def _connect(path: Path, durable: bool) -> sqlite3.Connection:
        try:
            conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
            conn.row_factory = sqlite3.Row
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute(f"PRAGMA synchronous={'FULL' if durable else 'NORMAL'}")
            conn.execute("PRAGMA journal_size_limit=67108864")
            return conn
        except sqlite3.Error as exc:
            raise MissionStoreError(f"cannot open mission store {path}: {exc}") from exc

    @classmethod
    def create(cls, directory: str | Path, cfg: WVNConfig) -> MissionStore:
        """A new, empty store in ``directory`` (created if needed) for a mission run with ``cfg``.

        Raises:
            MissionStoreError: ``directory`` already holds a mission (resume it instead), or the
                store cannot be created.
        """
        folder = Path(directory)
        path = folder / STORE_NAME
        if path.exists():
            raise MissionStoreError(
                f"{folder} already holds a mission ({STORE_NAME}); resume it, or choose a new "
                "folder"
            )
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MissionStoreError(f"cannot create the mission folder {folder}: {exc}") from exc
        conn = cls._connect(path, cfg.persistence.durable)
        meta = {"format": _FORMAT, "version": str(_VERSION),
                "config": json.dumps(config_to_dict(cfg))}  # fmt: skip
        try:
            conn.execute("BEGIN IMMEDIATE")
            for stmt in filter(str.strip, _SCHEMA.split(";")):
                conn.execute(stmt)
            conn.executemany("INSERT INTO meta VALUES (?, ?)", meta.items())
            conn.execute("COMMIT")
        except sqlite3.Error as exc:
            conn.close()
            raise MissionStoreError(f"cannot create mission store {path}: {exc}") from exc
        return cls(path, conn)

    @classmethod
    def open(cls, directory: str | Path) -> MissionStore:
        """The store of the mission in ``directory``.

        Raises:
            MissionStoreError: no mission there, or a file that is not a wvn mission store (or
                of another version).
        """
        folder = Path(directory)
        path = folder / STORE_NAME
        if not path.is_file():
            raise MissionStoreError(f"no mission to resume in {folder}: {STORE_NAME} not found")
        try:
            conn = cls._connect(path, durable=True)
        except MissionStoreError as exc:
            raise MissionStoreError(f"{path} is not a wvn mission store: {exc.__cause__}") from exc
        try:
            meta = {r["key"]: r["value"] for r in conn.execute("SELECT key, value FROM meta")}
        except sqlite3.Error as exc:
            conn.close()
            raise MissionStoreError(f"{path} is not a wvn mission store: {exc}") from exc
        if meta.get("format") != _FORMAT or meta.get("version") != str(_VERSION):
            conn.close()
            raise MissionStoreError(
                f"{path} is a {meta.get('format')!r} store version {meta.get('version')!r}; this "
                f"wvn reads {_FORMAT!r} version {_VERSION}"
            )
        cls._add_far_column(conn, path)
        store = cls(path, conn)
        durable = store.config().persistence.durable
        conn.execute(f"PRAGMA synchronous={'FULL' if durable else 'NORMAL'}")
        return store

    @staticmethod
    def _add_far_column(conn: sqlite3.Connection, path: Path) -> None:
        """Give a store written before 2026-12-23 the ``far`` column of ``nodes`` (NULL: the
        nodes' far ground unknown, every unsupervised segment a negative)."""
        try:
            columns = {r["name"] for r in conn.execute("PRAGMA table_info(nodes)")}
            if "far" not in columns:
                conn.execute("ALTER TABLE nodes ADD COLUMN far BLOB")
        except sqlite3.Error as exc:
            conn.close()
            raise MissionStoreError(f"{path} is not a wvn mission store: {exc}") from exc

    def config(self) -> WVNConfig:
        """The configuration the mission runs with.

        Raises:
            MissionStoreError: the stored configuration is missing or invalid.
        """
        row = self._db.execute("SELECT value FROM meta WHERE key = 'config'").fetchone()
        try:
            return load_config_dict(json.loads(row["value"]))
        except (TypeError, ValueError, ConfigError) as exc:
            raise MissionStoreError(f"{self.path} holds an invalid configuration: {exc}") from exc

    def close(self) -> None:
        """Close the database (the store stays on disk)."""
        with self._lock:
            self._db.close()

    @property
    def snapshots(self) -> int:
        """Snapshots written to this store so far."""
        return self._seq

    def last_snapshot(self) -> dict[str, Any] | None:
        """The newest row of the ``snapshots`` table (``seq``, ``mission_t``, ``wall``, ...)."""
        row = self._db.execute("SELECT * FROM snapshots ORDER BY seq DESC LIMIT 1").fetchone()
        return None if row is None else dict(row)

    # --- writing --------------------------------------------------------------------------------
    def save(
        self,
        pipe: WVNPipeline,
        progress: dict[str, Any] | None = None,
        arrays: dict[str, NDArray[Any]] | None = None,
        mission_t: float | None = None,
    ) -> SnapshotInfo:
        """Write a snapshot of ``pipe`` (and the caller's JSON ``progress`` and ``arrays``) in
        one transaction: after a crash the store holds this snapshot whole or the previous one.

        Raises:
            InputError: ``progress`` is not plain JSON (nothing is written).
            CheckpointError: the learner's state is not finite (nothing is written).
            MissionStoreError: the database cannot be written (the previous snapshot stays).
        """
        t0 = time.perf_counter()
        try:
            progress_json = json.dumps(progress or {}, allow_nan=False).encode()
        except (TypeError, ValueError) as exc:
            raise InputError(f"snapshot progress must be plain JSON values: {exc}") from exc
        learner = encode_checkpoint(learner_payload(pipe.learner, where=self.path))
        with self._lock:
            rows, removed, relabel, graph = self._graph_rows(pipe)
            own_json, own_arrays = pipe.persistent_state()
            state = {
                "learner": learner,
                "pipeline": json.dumps(own_json).encode(),
                "pipeline_arrays": _npz(own_arrays),
                "graph": _npz(graph),
                "progress": progress_json,
                "progress_arrays": _npz(arrays or {}, compress=True),
            }
            size = sum(len(v) for v in state.values()) + sum(len(r[2]) for r in relabel)
            size += sum(len(r[5]) + len(r[6]) + len(r[7]) + len(r[11] or b"") + len(r[12] or b"")
                        for r in rows)  # fmt: skip
            seq, n_nodes = self._seq + 1, len(pipe.mission_graph)
            record = (seq, mission_t, time.time(), n_nodes, len(rows), len(removed), size,
                      time.perf_counter() - t0)  # fmt: skip
            try:
                self._commit(rows, removed, relabel, state, record)
            except sqlite3.Error as exc:
                raise MissionStoreError(f"cannot write a snapshot to {self.path}: {exc}") from exc
            self._seq = seq
            for r in rows:
                self._written[r[0]] = r[1]
            for nid in removed:
                self._written.pop(nid, None)
        elapsed = time.perf_counter() - t0
        return SnapshotInfo(seq, mission_t, n_nodes, len(rows), len(removed), size, elapsed)

    def _graph_rows(
        self, pipe: WVNPipeline
    ) -> tuple[list[tuple[Any, ...]], list[int], list[tuple[int, str, bytes]], dict[str, Any]]:
        """Under the graph's lock: rows of the changed nodes, ids of the evicted ones, relabel
        rows, and the sampling order and last position."""
        graph = pipe.mission_graph
        with graph.lock:
            revs = graph.revisions()
            rows = []
            for nid, rev in revs.items():
                if self._written.get(nid) != rev:
                    node = graph.get(nid)
                    assert node is not None
                    rows.append(_node_row(node, rev))
            removed = [nid for nid in self._written if nid not in revs]
            relabel = [_relabel_row(nid, st) for nid, st in graph.relabel_states().items()]
            last = graph.last_position
            meta = {
                "valid": np.array(graph.valid_order(), np.int64),
                "last_position": np.zeros(0) if last is None else last,
            }
        return rows, removed, relabel, meta

    def _commit(
        self,
        rows: list[tuple[Any, ...]],
        removed: list[int],
        relabel: list[tuple[int, str, bytes]],
        state: dict[str, bytes],
        record: tuple[Any, ...],
    ) -> None:
        """One transaction: the rows, the state, and the snapshot's ``record`` (its ``seconds``
        stop before the commit's flush)."""
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            db.executemany(f"INSERT OR REPLACE INTO nodes ({_NODE_COLUMNS}) VALUES "
                           f"({', '.join('?' * 15)})", rows)  # fmt: skip
            db.executemany("DELETE FROM nodes WHERE id = ?", [(nid,) for nid in removed])
            db.execute("DELETE FROM relabel")
            db.executemany("INSERT INTO relabel VALUES (?, ?, ?)", relabel)
            db.executemany("INSERT OR REPLACE INTO state VALUES (?, ?)", state.items())
            db.execute("INSERT INTO snapshots VALUES (?, ?, ?, ?, ?, ?, ?, ?)", record)
            db.execute("DELETE FROM snapshots WHERE seq <= ?", (record[0] - _KEEP_SNAPSHOTS,))
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise

    # --- reading --------------------------------------------------------------------------------
    def load(self, pipe: WVNPipeline) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
        """Restore ``pipe`` (built with :meth:`config`) to the last snapshot.

        Returns:
            The caller's ``progress`` and ``arrays`` of that snapshot.

        Raises:
            MissionStoreError: no snapshot yet, or a damaged or malformed one (the message names
                the part); ``pipe`` may then be half restored and must be discarded.
        """
        with self._lock:
            state = {r["key"]: bytes(r["data"]) for r in self._db.execute("SELECT * FROM state")}
            if "learner" not in state:
                raise MissionStoreError(f"{self.path} holds no snapshot yet: nothing to resume")
            rows = self._db.execute(f"SELECT {_NODE_COLUMNS} FROM nodes ORDER BY id").fetchall()
            nodes = [_node_from_row(r) for r in rows]
            revs = {int(r["id"]): int(r["rev"]) for r in rows}
            relabel = {
                int(r["id"]): _relabel_from_row(r)
                for r in self._db.execute("SELECT * FROM relabel")
            }
        try:
            payload = decode_checkpoint(state["learner"], f"{self.path}:learner")
            pipe.learner.load_state_dict(payload["learner"])
        except CheckpointError as exc:
            raise MissionStoreError(f"mission store {self.path}: {exc}") from exc
        graph = _un_npz(state["graph"], "the mission graph state")
        try:
            last = graph["last_position"]
            pipe.mission_graph.restore(
                nodes, revs, [int(v) for v in graph["valid"]], relabel, last if last.size else None
            )
            own = json.loads(state["pipeline"])
            pipe.restore_persistent_state(own, _un_npz(state["pipeline_arrays"], "pipeline state"))
            progress = json.loads(state["progress"])
        except (InputError, KeyError, ValueError, TypeError) as exc:
            raise MissionStoreError(f"mission store {self.path} is malformed: {exc}") from exc
        return progress, _un_npz(state["progress_arrays"], "the progress arrays")
