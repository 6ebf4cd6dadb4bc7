"""Mission graph: the compact store of training data over a whole mission (paper III-C).

Each mission node keeps what learning needs for good (per-segment features ``f_n`` as float16 and
their supervision ``tau_n``) and, while the robot is still within the reprojection range, what
relabelling needs (the segmentation ``M``, the graph interaction's relabel state, e.g. its
auxiliary image ``S``, and optionally the image as JPEG). Once a node leaves that range it can
never be relabelled, so :meth:`MissionGraph.freeze` drops its segmentation, relabel state and
image (keeping an optional thumbnail). A 1.4 km mission at ``d_mis = 0.2`` m (7000 nodes)
with ``n = 100`` segments and ``E = 200`` float16 features then holds ~302 MB (288 MiB): 280 MB of
features, ~18 MB of labels, poses and object overhead, and ~4 MB of segmentations and JPEGs of the
16 nodes still in reprojection range (3 m, 448 x 448), whose float32 ``S`` add ~13 MB while the
robot moves.

Thread model: one re-entrant lock guards the graph; a background learner may :meth:`sample` while
the main thread adds and relabels nodes. Labels are replaced, never written in place, so a sampled
node always shows one consistent label vector.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from wvn.config import GraphConfig
from wvn.errors import InputError
from wvn.geometry import check_pose

__all__ = ["MissionGraph", "MissionNode", "RelabelState", "compact_segments"]

_NODE_OVERHEAD = 1900
"""Bytes per node beyond its payload, counted by :meth:`MissionGraph.memory_bytes`: Python objects,
array and tensor headers, allocator slack and the graph's indices (process RSS growth over 6000
added nodes minus their payload, CPython 3.11, glibc, torch 2.x: 1.86 kB)."""
_STATE_VERSION = 1


class RelabelState(Protocol):
    """What the graph interaction keeps for a node between relabellings (e.g. its auxiliary
    image ``S``, :class:`~wvn.supervision.reprojection.AuxiliaryImage`)."""

    @property
    def nbytes(self) -> int:
        """Bytes held, for :meth:`MissionGraph.memory_bytes`."""
        ...


def compact_segments(segments: ArrayLike, n_segments: int | None = None) -> NDArray[np.integer]:
    """Store segment ids ``(H, W)`` in the smallest unsigned dtype that holds them.

    Raises:
        InputError: not 2-D integers, negative ids, or ids ``>= n_segments`` when given.
    """
    seg = np.asarray(segments)
    if seg.ndim != 2 or not np.issubdtype(seg.dtype, np.integer):
        raise InputError(f"segments must be a (H, W) integer array, got {seg.dtype} {seg.shape}")
    lo, hi = (int(seg.min()), int(seg.max())) if seg.size else (0, 0)
    if lo < 0 or (n_segments is not None and hi >= n_segments):
        raise InputError(f"segment ids must lie in [0, {n_segments}), got [{lo}, {hi}]")
    dtype = np.uint8 if hi < 256 else np.uint16 if hi < 65536 else np.uint32
    return np.ascontiguousarray(seg, dtype=dtype)


def _check_labels(labels: ArrayLike, n: int) -> NDArray[np.float32]:
    arr = np.array(labels, dtype=np.float32).reshape(-1)
    if arr.shape != (n,):
        raise InputError(f"labels must have shape ({n},) (one per segment), got {np.shape(labels)}")
    if not np.all(np.isfinite(arr)) or (n and (arr.min() < 0.0 or arr.max() > 1.0)):
        raise InputError("labels must be finite and lie in [0, 1]")
    return arr


def _compact_features(features: object) -> torch.Tensor:
    if not isinstance(features, torch.Tensor) or features.ndim != 2:
        raise InputError(f"features must be a (n, E) torch tensor, got {type(features).__name__}")
    f = features.detach().to("cpu", torch.float16)
    # min/max propagate NaN and, unlike isfinite, need no (n, E) temporary (heap fragmentation
    # from those adds ~0.7 kB per node over a mission)
    v = f.numpy()
    if f.numel() and not (np.isfinite(v.min()) and np.isfinite(v.max())):
        raise InputError("features contain NaN or infinite values (or overflow float16)")
    # A view into a larger tensor would keep the whole storage alive: copy it out.
    if not f.is_contiguous() or f.untyped_storage().nbytes() > f.numel() * f.element_size():
        f = f.contiguous().clone()
    return f


@dataclass(slots=True)
class MissionNode:
    """One mission node: a camera frame and its per-segment training data.

    Attributes:
        id: unique id within the mission.
        t: capture time, s.
        T_world_base: ``(4, 4)`` base pose at capture.
        T_world_cam: ``(4, 4)`` pose of the optical frame at capture.
        K: ``(3, 3)`` intrinsics at the model input size (that of ``segments``).
        segments: ``(H, W)`` segment ids (stored as uint8/uint16), ``None`` once frozen.
        features: ``(n, E)`` float16 CPU tensor, one embedding per segment.
        labels: ``(n,)`` float32 supervision ``tau_n`` in ``[0, 1]`` (0: untouched).
        image: JPEG bytes of the image (a thumbnail once frozen), or ``None``.
        supervised: whether any label is nonzero (derived from ``labels``; valid for training).
        far_ground: ``(n,)`` bool, the segments of ground beyond the footprints' reach
            (:mod:`wvn.supervision.reach`), or ``None`` when unknown (no camera geometry).
    """

    id: int
    t: float
    T_world_base: NDArray[np.float64]
    T_world_cam: NDArray[np.float64]
    K: NDArray[np.float64]
    segments: NDArray[np.integer] | None
    features: torch.Tensor
    labels: NDArray[np.float32]
    image: bytes | None = None
    supervised: bool = False
    far_ground: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        self.id = int(self.id)
        self.t = float(self.t)
        if not np.isfinite(self.t):
            raise InputError(f"mission node time must be finite, got {self.t}")
        self.T_world_base = check_pose(self.T_world_base, "T_world_base").copy()
        self.T_world_cam = check_pose(self.T_world_cam, "T_world_cam").copy()
        K = np.array(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise InputError(f"K must be a finite (3, 3) matrix, got shape {K.shape}")
        self.K = K
        self.features = _compact_features(self.features)
        n = self.features.shape[0]
        self.labels = _check_labels(self.labels, n)
        if self.segments is not None:
            self.segments = compact_segments(self.segments, n)
        if self.image is not None and not isinstance(self.image, bytes | bytearray):
            raise InputError(f"image must be JPEG bytes or None, got {type(self.image).__name__}")
        if self.image is not None:
            self.image = bytes(self.image)
        self.supervised = bool(np.any(self.labels != 0))
        if self.far_ground is not None:
            far = np.asarray(self.far_ground)
            if far.shape != (n,) or far.dtype != np.bool_:
                raise InputError(
                    f"far_ground must be a ({n},) bool array (one per segment), got "
                    f"{far.dtype} {far.shape}"
                )
            self.far_ground = np.array(far)

    @property
    def frozen(self) -> bool:
        """No segmentation any more: the node can no longer be relabelled."""
        return self.segments is None

    @property
    def position(self) -> NDArray[np.float64]:
        """``(3,)`` base position in world."""
        return self.T_world_base[:3, 3]

    def payload_bytes(self) -> int:
        """Bytes held by the node's arrays, tensors and image."""
        total = self.features.numel() * self.features.element_size() + self.labels.nbytes
        total += self.far_ground.nbytes if self.far_ground is not None else 0
        total += self.T_world_base.nbytes + self.T_world_cam.nbytes + self.K.nbytes
        if self.segments is not None:
            total += self.segments.nbytes
        if self.image is not None:
            total += len(self.image)
        return int(total)


def _check_position(position: ArrayLike) -> NDArray[np.float64]:
    p = np.asarray(position, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InputError(f"position must be 3 finite values, got {np.asarray(position).tolist()}")
    return p


def _thumbnail(jpeg: bytes, size: int, quality: int) -> bytes | None:
    """Re-encode a JPEG with its longest side at most ``size`` px; ``None`` if it cannot decode."""
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        return None
    h, w = img.shape[:2]
    scale = size / max(h, w)
    if scale < 1.0:
        dsize = (max(1, round(w * scale)), max(1, round(h * scale)))
        img = cv2.resize(img, dsize, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else None


class MissionGraph:
    """All mission nodes, spaced by ``cfg.d_mis``, in insertion order.

    Keeps an index of the valid nodes (>= 1 nonzero label) for O(k) sampling, and of the nodes not
    yet frozen. Beyond ``cfg.max_mission_nodes`` (when set) it evicts the oldest frozen node,
    else the oldest node. Each node has a revision, bumped whenever it changes, so that mission
    persistence writes only what changed (:mod:`wvn.mission_store`).
    """

    def __init__(self, cfg: GraphConfig) -> None:
        self.cfg = cfg
        self._lock = threading.RLock()
        self._clear()

    def _clear(self) -> None:
        self._nodes: dict[int, MissionNode] = {}
        self._active: dict[int, MissionNode] = {}
        self._relabel: dict[int, RelabelState] = {}
        self._valid: list[int] = []
        self._valid_pos: dict[int, int] = {}
        self._ever_valid: set[int] = set()
        self._last_position: NDArray[np.float64] | None = None
        self._shared_K: NDArray[np.float64] | None = None
        # base positions in insertion order, for vectorised range queries
        self._pos = np.empty((64, 3))
        self._pos_ids: list[int] = []
        # revision of each node: a counter bumped whenever the node changes (mission persistence
        # writes only the nodes whose revision moved since its last snapshot)
        self._rev: dict[int, int] = {}
        self._counter = 0

    def _touch(self, node_id: int) -> None:
        self._counter += 1
        self._rev[node_id] = self._counter

    # ------------------------------------------------------------------ adding
    def should_add(self, T_world_base: ArrayLike) -> bool:
        """Whether the robot is ``>= d_mis`` from the last added node (``True`` when empty).

        Raises:
            InputError: NaN/inf or malformed pose.
        """
        pos = check_pose(T_world_base, "T_world_base")[:3, 3]
        with self._lock:
            if self._last_position is None:
                return True
            return bool(np.linalg.norm(pos - self._last_position) >= self.cfg.d_mis - 1e-9)

    def add(self, node: MissionNode) -> None:
        """Append a node (validated when it was built). Evicts the oldest past the size bound.

        Raises:
            InputError: the id is already in the graph, or the node's pose became non-finite.
        """
        check_pose(node.T_world_base, "node.T_world_base")
        check_pose(node.T_world_cam, "node.T_world_cam")
        with self._lock:
            if node.id in self._nodes:
                raise InputError(f"mission node id {node.id} is already in the graph")
            if self._shared_K is not None and np.array_equal(node.K, self._shared_K):
                node.K = self._shared_K  # one camera: one K for all nodes, not 7000 copies
            else:
                node.K.setflags(write=False)
                self._shared_K = node.K
            self._insert(node)
            self._last_position = node.position.copy()
            limit = self.cfg.max_mission_nodes
            while limit is not None and len(self._nodes) > limit:
                self._remove(self._eviction_candidate())

    def _eviction_candidate(self) -> int:
        """The oldest frozen node (it can never be relabelled), else the oldest node."""
        for node_id, node in self._nodes.items():
            if node.frozen:
                return node_id
        return next(iter(self._nodes))

    def _insert(self, node: MissionNode) -> None:
        self._nodes[node.id] = node
        if not node.frozen:
            self._active[node.id] = node
        self._set_valid(node.id, node.supervised)
        n = len(self._pos_ids)
        if n == self._pos.shape[0]:
            self._pos = np.concatenate([self._pos, np.empty_like(self._pos)])
        self._pos[n] = node.position
        self._pos_ids.append(node.id)
        self._touch(node.id)

    def _remove(self, node_id: int) -> None:
        """Drop a node (eviction)."""
        self._nodes.pop(node_id)
        self._rev.pop(node_id, None)
        self._active.pop(node_id, None)
        self._relabel.pop(node_id, None)
        self._set_valid(node_id, False)
        i = self._pos_ids.index(node_id)
        del self._pos_ids[i]
        n = len(self._pos_ids)
        self._pos[i:n] = self._pos[i + 1 : n + 1]

    def _set_valid(self, node_id: int, valid: bool) -> None:
        if valid and node_id not in self._valid_pos:
            self._valid_pos[node_id] = len(self._valid)
            self._valid.append(node_id)
            self._ever_valid.add(node_id)
        elif not valid and node_id in self._valid_pos:
            i = self._valid_pos.pop(node_id)
            last = self._valid.pop()
            if last != node_id:  # move the last entry into the hole
                self._valid[i] = last
                self._valid_pos[last] = i

    # ------------------------------------------------------------------ queries
    def nodes(self) -> list[MissionNode]:
        """A snapshot of all nodes, oldest first."""
        with self._lock:
            return list(self._nodes.values())

    def get(self, node_id: int) -> MissionNode | None:
        with self._lock:
            return self._nodes.get(node_id)

    @property
    def last(self) -> MissionNode | None:
        """The newest node still stored."""
        with self._lock:
            return next(reversed(self._nodes.values()), None)

    def nodes_in_range(self, position: ArrayLike, radius: float) -> list[MissionNode]:
        """Nodes whose base lies within ``radius`` m (3-D) of ``position`` ``(3,)``, oldest first.

        Frozen nodes are included; they have ``segments is None``.
        """
        p = _check_position(position)
        with self._lock:
            n = len(self._pos_ids)
            near = np.flatnonzero(np.linalg.norm(self._pos[:n] - p, axis=1) <= radius)
            return [self._nodes[self._pos_ids[int(i)]] for i in near]

    @property
    def num_valid(self) -> int:
        """Number of nodes with at least one nonzero label."""
        with self._lock:
            return len(self._valid)

    @property
    def num_ever_valid(self) -> int:
        """Number of nodes that have been valid at some time, evicted ones included (it never
        falls while the mission goes on: a measure of how much supervised data it has given)."""
        with self._lock:
            return len(self._ever_valid)

    def sample(self, k: int, rng: np.random.Generator) -> list[MissionNode]:
        """``min(k, num_valid)`` distinct valid nodes, drawn uniformly with ``rng``."""
        with self._lock:
            n = len(self._valid)
            if n == 0 or k <= 0:
                return []
            idx = rng.choice(n, size=min(int(k), n), replace=False)
            return [self._nodes[self._valid[int(i)]] for i in idx]

    # ------------------------------------------------------------------ updates
    def update_labels(self, node: MissionNode, labels: ArrayLike) -> None:
        """Replace a node's supervision ``tau_n`` (a new array; readers never see a partial write).

        Raises:
            InputError: the node is not in this graph, or ``labels`` is not ``(n,)`` in ``[0, 1]``.
        """
        with self._lock:
            if self._nodes.get(node.id) is not node:
                raise InputError(f"mission node {node.id} is not in this graph")
            new = _check_labels(labels, node.features.shape[0])
            node.labels = new
            node.supervised = bool(np.any(new != 0))
            self._set_valid(node.id, node.supervised)
            self._touch(node.id)

    def relabel_state(self, node: MissionNode) -> RelabelState | None:
        """The state stored by :meth:`set_relabel_state` for a node not yet frozen, or ``None``."""
        with self._lock:
            return self._relabel.get(node.id) if self._active.get(node.id) is node else None

    def set_relabel_state(self, node: MissionNode, state: RelabelState) -> None:
        """Keep ``state`` with a node until it is frozen or evicted (ignored if it already is)."""
        with self._lock:
            if self._active.get(node.id) is node:
                self._relabel[node.id] = state

    def set_image(self, node: MissionNode, jpeg: bytes) -> None:
        """Attach a node's JPEG after it was added (the pipeline encodes it off the inference
        path); a node frozen meanwhile gets the thumbnail, an evicted one nothing."""
        with self._lock:
            if self._nodes.get(node.id) is not node:
                return
            if self._active.get(node.id) is node:
                node.image = jpeg
            elif self.cfg.thumbnail_size > 0:
                node.image = _thumbnail(jpeg, self.cfg.thumbnail_size, self.cfg.thumbnail_quality)
            self._touch(node.id)

    def freeze(self, node: MissionNode) -> None:
        """Drop what only relabelling needs: the segmentation, the relabel state, and the image
        unless a thumbnail is configured (``cfg.thumbnail_size``). Features and labels stay."""
        with self._lock:
            if node.segments is None and node.id not in self._active:
                return
            node.segments = None
            self._relabel.pop(node.id, None)
            if node.image is not None:
                size = self.cfg.thumbnail_size
                node.image = (
                    _thumbnail(node.image, size, self.cfg.thumbnail_quality) if size > 0 else None
                )
            self._active.pop(node.id, None)
            if node.id in self._nodes:
                self._touch(node.id)

    def freeze_out_of_range(self, position: ArrayLike, radius: float) -> int:
        """Freeze every not-yet-frozen node farther than ``radius`` m from ``position``.

        Returns:
            The number of nodes frozen.
        """
        p = _check_position(position)
        with self._lock:
            far = [n for n in self._active.values() if np.linalg.norm(n.position - p) > radius]
            for n in far:
                self.freeze(n)
        return len(far)

    def memory_bytes(self) -> int:
        """Approximate bytes held: every node's payload (a shared ``K`` once) plus ~1.9 kB of
        object and allocator overhead per node, and the relabel states of the unfrozen nodes."""
        with self._lock:
            nodes = list(self._nodes.values())
            states = sum(st.nbytes for st in self._relabel.values())
        total = states + sum(n.payload_bytes() - n.K.nbytes + _NODE_OVERHEAD for n in nodes)
        return total + sum(k.nbytes for k in {id(n.K): n.K for n in nodes}.values())

    def __len__(self) -> int:
        with self._lock:
            return len(self._nodes)

    # ------------------------------------------------------------------ persistence
    @property
    def lock(self) -> threading.RLock:
        """The graph's re-entrant lock: hold it to read several things consistently."""
        return self._lock

    def revisions(self) -> dict[int, int]:
        """Node id -> revision (it grows whenever the node is added or changed), oldest first."""
        with self._lock:
            return dict(self._rev)

    def valid_order(self) -> list[int]:
        """Ids of the valid nodes in the order :meth:`sample` indexes them."""
        with self._lock:
            return list(self._valid)

    def relabel_states(self) -> dict[int, RelabelState]:
        """Node id -> relabel state of the nodes not yet frozen that have one."""
        with self._lock:
            return dict(self._relabel)

    @property
    def last_position(self) -> NDArray[np.float64] | None:
        """Base position of the last node added (``should_add`` measures from it)."""
        with self._lock:
            return None if self._last_position is None else self._last_position.copy()

    def restore(
        self,
        nodes: list[MissionNode],
        revisions: dict[int, int],
        valid_order: list[int],
        relabel: dict[int, RelabelState],
        last_position: NDArray[np.float64] | None,
    ) -> None:
        """Replace the content with a persisted mission (:mod:`wvn.mission_store`): the nodes
        oldest first, their revisions, the sampling order of the valid nodes and the relabel
        states, so that the graph samples and relabels exactly as the one persisted.

        Raises:
            InputError: duplicated ids, a valid order that is not the set of supervised nodes,
                relabel states of unknown or frozen nodes, a bad last position. The graph is
                unchanged then.
        """
        ids = [n.id for n in nodes]
        if len(set(ids)) != len(ids):
            raise InputError("persisted mission graph has duplicated node ids")
        supervised = {n.id for n in nodes if n.supervised}
        if len(valid_order) != len(supervised) or set(valid_order) != supervised:
            raise InputError(
                f"persisted mission graph: the sampling order lists {len(valid_order)} nodes, "
                f"{len(supervised)} nodes are supervised"
            )
        active = {n.id for n in nodes if not n.frozen}
        if not set(relabel) <= active:
            raise InputError(
                f"persisted mission graph has relabel states of frozen or unknown nodes "
                f"{sorted(set(relabel) - active)[:5]}"
            )
        last = None if last_position is None else _check_position(last_position)
        with self._lock:
            self._clear()
            for node in nodes:
                if self._shared_K is not None and np.array_equal(node.K, self._shared_K):
                    node.K = self._shared_K
                else:
                    node.K.setflags(write=False)
                    self._shared_K = node.K
                self._insert(node)
            self._valid = list(valid_order)
            self._valid_pos = {nid: i for i, nid in enumerate(self._valid)}
            self._relabel = dict(relabel)
            self._rev = {nid: int(revisions.get(nid, 0)) for nid in ids}
            self._counter = max(self._rev.values(), default=0)
            self._last_position = last

    def state_dict(self) -> dict[str, Any]:
        """Tensors and plain types only, loadable by ``torch.load(..., weights_only=True)``."""
        with self._lock:
            nodes = [
                {
                    "id": n.id,
                    "t": n.t,
                    "T_world_base": torch.from_numpy(n.T_world_base.copy()),
                    "T_world_cam": torch.from_numpy(n.T_world_cam.copy()),
                    "K": torch.from_numpy(n.K.copy()),
                    "segments": None
                    if n.segments is None
                    else torch.from_numpy(n.segments.astype(np.int32)),
                    "features": n.features.clone(),
                    "labels": torch.from_numpy(n.labels.copy()),
                    "far_ground": None
                    if n.far_ground is None
                    else torch.from_numpy(n.far_ground.copy()),
                    "image": None
                    if n.image is None
                    else torch.frombuffer(bytearray(n.image), dtype=torch.uint8),
                }
                for n in self._nodes.values()
            ]
            last = self._last_position
            last_t = None if last is None else torch.from_numpy(last.copy())
            return {"version": _STATE_VERSION, "nodes": nodes, "last_position": last_t}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Replace the graph's content with a :meth:`state_dict`; on error the graph is unchanged.

        Raises:
            InputError: wrong version or malformed node entries.
        """
        if not isinstance(state, dict) or state.get("version") != _STATE_VERSION:
            got = state.get("version") if isinstance(state, dict) else type(state).__name__
            raise InputError(f"mission graph state must have version {_STATE_VERSION}, got {got}")
        built: list[MissionNode] = []
        try:
            for d in state["nodes"]:
                seg = d["segments"]
                img = d["image"]
                far = d.get("far_ground")  # absent in states written before 2026-12-23
                built.append(
                    MissionNode(
                        id=int(d["id"]),
                        t=float(d["t"]),
                        T_world_base=d["T_world_base"].numpy(),
                        T_world_cam=d["T_world_cam"].numpy(),
                        K=d["K"].numpy(),
                        segments=None if seg is None else seg.numpy(),
                        features=d["features"],
                        labels=d["labels"].numpy(),
                        image=None if img is None else img.numpy().tobytes(),
                        far_ground=None if far is None else far.numpy(),
                    )
                )
        except (KeyError, TypeError, AttributeError) as exc:
            raise InputError(f"malformed mission graph state: {exc!r}") from exc
        last = state.get("last_position")
        with self._lock:
            self._clear()
            for node in built:
                self._insert(node)
            self._last_position = None if last is None else last.numpy().astype(np.float64)
