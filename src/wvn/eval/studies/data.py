"""Per-segment datasets of the studies, collected once and cached on disk.

A :class:`SegmentData` holds, for every frame of a dataset, its segments' raw features, their
self-supervision labels, their pixel areas and their ground-truth pixel counts (traversable and
untraversable, whole frame and lower half), so that every study trains and scores on exactly
the same numbers without touching a renderer or a backbone again.

Two stages, each cached in an ``.npz`` file (``numpy.load(allow_pickle=False)``: loading never
runs code; a file that does not load or lacks a key is rebuilt):

1. **recording** (:func:`record_world`): the world's demonstration (the route of ``wvn demo``
   with its detours) is driven through a :class:`WVNPipeline` that never learns; every mission
   node keeps its rendered image, its segment map's checksum and its final self-supervision
   labels; the world's held-out views keep their image and ground truth. Key: world, seed, and
   the renderer, demonstration, supervision and segmentation settings. The segmentation works on
   the image alone, so the labels do not depend on the backbone and one recording serves every
   backbone.
2. **features** (:func:`featurize_world`, :func:`featurize_rugd`): each frame goes through the
   backbone of the configuration (segments re-made and checked against the recording). Key: the
   recording's key plus the backbone settings (and ``random_init``).

Frames of a world: ``node`` (demonstration frames, in time order: the first
``train_fraction`` train, the rest validate against the binarised self-supervision labels, the
paper's *SELF* metric), ``view`` (the held-out views of the same world seed) and ``unseen``
(the held-out views of other seeds of the world, never driven, :func:`render_views`: the
paper's *GT* test on scenes the learner has never seen). Frames of RUGD:
every labelled frame, grouped by sequence (leave one sequence out), labelled with the traversable
ground truth inside the path trapezoid (as :mod:`wvn.eval.offline`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import zipfile
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from wvn.config import WVNConfig, config_to_dict
from wvn.errors import InputError

if TYPE_CHECKING:
    from wvn.features.extractor import ExtractedFeatures
    from wvn.sim.simulator import Simulator
    from wvn.sim.worlds import World

__all__ = [
    "FRAME_NODE",
    "FRAME_UNSEEN",
    "FRAME_VIEW",
    "CacheError",
    "Recording",
    "SegmentData",
    "featurize_rugd",
    "featurize_world",
    "load_npz",
    "record_world",
    "render_views",
    "save_npz",
    "segment_counts",
    "settings_key",
]

FRAME_NODE = 0
"""Frame kind: a demonstration frame (a mission node): labelled by self-supervision."""
FRAME_VIEW = 1
"""Frame kind: a held-out view of the recording's world seed: ground truth only."""
FRAME_UNSEEN = 2
"""Frame kind: a held-out view of another seed of the world (never driven): ground truth only."""

CACHE_VERSION = 1
"""Bumped whenever the content of a cache file changes meaning (old files are then rebuilt)."""


class CacheError(InputError):
    """A cache file that does not load, or whose content does not match its key."""


# --- cache files --------------------------------------------------------------------------------


def settings_key(parts: dict[str, Any]) -> str:
    """A short stable hash of the JSON of ``parts`` (the settings a cached file depends on)."""
    blob = json.dumps({"version": CACHE_VERSION, **parts}, sort_keys=True, default=str)
    return hashlib.blake2b(blob.encode(), digest_size=8).hexdigest()


def save_npz(path: Path, arrays: dict[str, NDArray[Any]]) -> None:
    """Write ``arrays`` (plain numeric / string arrays, no objects) atomically to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    for k, v in arrays.items():
        if np.asarray(v).dtype == object:
            raise InputError(f"cache array {k!r} has dtype object; only plain arrays are stored")
    np.savez_compressed(tmp, **arrays)  # type: ignore[arg-type]
    tmp.replace(path)


def load_npz(path: Path, keys: Sequence[str]) -> dict[str, NDArray[Any]]:
    """Read the arrays ``keys`` of ``path`` without unpickling anything.

    Raises:
        CacheError: the file does not load as an ``.npz`` of plain arrays or lacks a key.
    """
    try:
        with np.load(path, allow_pickle=False) as f:
            missing = [k for k in keys if k not in f.files]
            if missing:
                raise CacheError(f"cache file {path} lacks {missing}")
            return {k: np.asarray(f[k]) for k in keys}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise CacheError(f"cache file {path} does not load: {exc}") from exc


def _cached(
    path: Path,
    keys: Sequence[str],
    build: Callable[[], dict[str, NDArray[Any]]],
    log: Callable[[str], None] | None,
) -> dict[str, NDArray[Any]]:
    """The arrays of ``path`` if it loads with every key, else ``build()`` written there."""
    if path.exists():
        try:
            return load_npz(path, keys)
        except CacheError as exc:
            if log is not None:
                log(f"rebuilding: {exc}")
    arrays = build()
    save_npz(path, arrays)
    return arrays


# --- the dataset --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SegmentData:
    """Every segment of every frame of one dataset (a world recording or RUGD), flat.

    Per segment (``S`` rows): ``features`` ``(S, E)`` float16 raw embeddings, ``labels``
    self-supervision ``tau_n`` in ``[0, 1]`` (0: untouched), ``area`` pixels at the backbone
    input size, ``counts`` ``(S, 4)`` ground-truth pixels (traversable, untraversable,
    traversable in the lower half, untraversable in the lower half) and ``frame`` its frame.
    Per frame (``F``): ``kind`` (:data:`FRAME_NODE` / :data:`FRAME_VIEW`), ``group`` (RUGD
    sequence index, else 0), ``row_pos`` / ``row_neg`` ``(F, H)`` ground-truth pixels per image
    row (for the horizon baseline). ``group_names`` name the groups; ``horizon_row`` is the
    baseline's row chosen on the demonstration frames (worlds; ``-1``: choose on the training
    frames).
    """

    features: NDArray[np.float16]
    labels: NDArray[np.float32]
    area: NDArray[np.float32]
    counts: NDArray[np.float32]
    frame: NDArray[np.int32]
    kind: NDArray[np.int8]
    group: NDArray[np.int16]
    row_pos: NDArray[np.float32]
    row_neg: NDArray[np.float32]
    group_names: tuple[str, ...]
    horizon_row: int

    KEYS = (
        "features",
        "labels",
        "area",
        "counts",
        "frame",
        "kind",
        "group",
        "row_pos",
        "row_neg",
        "group_names",
        "horizon_row",
    )

    @property
    def n_frames(self) -> int:
        return int(self.kind.shape[0])

    @property
    def feature_dim(self) -> int:
        return int(self.features.shape[1])

    def frames_of(self, kind: int) -> NDArray[np.int64]:
        """Indices of the frames of ``kind``, in order."""
        return np.flatnonzero(self.kind == kind)

    def segments_of(self, frames: Sequence[int] | NDArray[np.integer]) -> NDArray[np.int64]:
        """Row indices of the segments of ``frames``."""
        return np.flatnonzero(np.isin(self.frame, np.asarray(frames)))

    def to_arrays(self) -> dict[str, NDArray[Any]]:
        out = {k: getattr(self, k) for k in self.KEYS}
        out["group_names"] = np.asarray(self.group_names, dtype=np.str_)
        out["horizon_row"] = np.asarray(self.horizon_row, dtype=np.int64)
        return out

    @classmethod
    def from_arrays(cls, a: dict[str, NDArray[Any]]) -> SegmentData:
        n = a["features"].shape[0]
        if not all(a[k].shape[0] == n for k in ("labels", "area", "counts", "frame")):
            raise CacheError("cached segment arrays disagree in length")
        return cls(
            features=a["features"].astype(np.float16),
            labels=a["labels"].astype(np.float32),
            area=a["area"].astype(np.float32),
            counts=a["counts"].astype(np.float32),
            frame=a["frame"].astype(np.int32),
            kind=a["kind"].astype(np.int8),
            group=a["group"].astype(np.int16),
            row_pos=a["row_pos"].astype(np.float32),
            row_neg=a["row_neg"].astype(np.float32),
            group_names=tuple(str(s) for s in a["group_names"].tolist()),
            horizon_row=int(a["horizon_row"]),
        )


def segment_counts(
    segments: NDArray[np.integer], n: int, traversable: NDArray[np.bool_], valid: NDArray[np.bool_]
) -> NDArray[np.float32]:
    """``(n, 4)`` ground-truth pixels per segment: traversable, untraversable, and both in the
    lower image half, counted at the ground truth's resolution (segments resized nearest)."""
    h, w = traversable.shape
    seg = np.asarray(segments)
    if seg.shape != (h, w):
        seg = cv2.resize(seg.astype(np.int32), (w, h), interpolation=cv2.INTER_NEAREST)
    lower = np.zeros((h, w), dtype=bool)
    lower[h // 2 :] = True
    out = np.zeros((n, 4), dtype=np.float32)
    for j, m in enumerate(
        (
            traversable & valid,
            ~traversable & valid,
            traversable & valid & lower,
            ~traversable & valid & lower,
        )
    ):
        out[:, j] = np.bincount(seg[m].ravel(), minlength=n)[:n]
    return out


def _row_counts(
    traversable: NDArray[np.bool_], valid: NDArray[np.bool_]
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    pos = (traversable & valid).sum(1).astype(np.float32)
    neg = (~traversable & valid).sum(1).astype(np.float32)
    return pos, neg


def _checksum(segments: NDArray[np.integer]) -> int:
    return zlib.crc32(np.ascontiguousarray(segments, dtype=np.int32).tobytes())


# --- stage 1: recording a world -----------------------------------------------------------------


@dataclass(frozen=True)
class Recording:
    """What a world's demonstration left: node images and labels, held-out views."""

    node_rgb: NDArray[np.uint8]
    """``(N, H, W, 3)`` the mission nodes' rendered images, in time order."""
    node_gt: NDArray[np.uint8]
    """``(N, H, W)`` their ground truth (1 / 0 / 255 unknown)."""
    node_labels: NDArray[np.float32]
    """``(sum n_i,)`` final self-supervision labels of the nodes' segments, flat."""
    node_n_segments: NDArray[np.int32]
    node_checksum: NDArray[np.int64]
    """crc32 of each node's segment map (the featurise stage re-makes and checks it)."""
    view_rgb: NDArray[np.uint8]
    view_gt: NDArray[np.uint8]
    horizon_row: int
    """Best horizon row on the demonstration frames' ground truth (the demo's baseline)."""

    KEYS = (
        "node_rgb",
        "node_gt",
        "node_labels",
        "node_n_segments",
        "node_checksum",
        "view_rgb",
        "view_gt",
        "horizon_row",
    )


def recording_settings(cfg: WVNConfig, world: str, seed: int) -> dict[str, Any]:
    """Everything a recording depends on: world, seed, renderer, demonstration, supervision,
    segmentation and input size (not the backbone's weights or layers)."""
    d = config_to_dict(cfg)
    return {
        "world": world,
        "seed": int(seed),
        "sim": {k: v for k, v in d["sim"].items() if k not in ("world", "seed")},
        "demo": {k: d["demo"][k] for k in d["demo"] if k.startswith(("detour", "mud"))},
        "segmentation": d["segmentation"],
        "input_size": d["backbone"]["input_size"],
        "score": d["score"],
        "robot": d["robot"],
        "graph": d["graph"],
        "camera": d["camera"],
    }


def _recording_config(cfg: WVNConfig, world: str, seed: int) -> WVNConfig:
    """``cfg`` for the recording run: the world and seed, and the classical backbone (cheap; the
    recording keeps images and labels, not features)."""
    from wvn.sim.demo import demo_config

    c = demo_config(cfg, world, seed)
    bb = dataclasses.replace(c.backbone, name="classical", layers=(3,), weights=None)
    return dataclasses.replace(c, backbone=bb)


def _drive(cfg: WVNConfig) -> Recording:
    """Drive the demonstration of ``cfg.sim.world`` / ``seed`` without learning."""
    from wvn.pipeline import WVNPipeline
    from wvn.sim.demo import demonstration_operator
    from wvn.sim.operator import (
        best_horizon_row,
        demonstrate,
    )
    from wvn.sim.simulator import Simulator
    from wvn.sim.worlds import build_world

    sc = cfg.sim
    world = build_world(sc.world, sc.seed, sc)
    sim = Simulator(world, cfg)
    pipe = WVNPipeline(cfg)
    try:
        operator = demonstration_operator(world, cfg)
        rgb: dict[int, NDArray[np.uint8]] = {}
        gt: dict[int, NDArray[np.uint8]] = {}
        checks: dict[int, int] = {}
        demo_gts = []
        command = np.zeros(3)
        for s in demonstrate(sim, operator, sc.demo_duration):
            pipe.add_proprioception(s.t, s.T_world_base, s.twist, command)
            command = s.command
            if s.frame is None:
                continue
            f = s.frame
            res = pipe.add_image(s.t, f.rgb, f.camera, s.T_world_base, depth=f.depth)
            demo_gts.append(f.gt)
            node = res.mission_node
            if node is not None and node.segments is not None:
                rgb[node.id], gt[node.id] = f.rgb, f.gt
                checks[node.id] = _checksum(node.segments)
        pipe.flush()
        nodes = sorted((n for n in pipe.mission_graph.nodes() if n.id in rgb), key=lambda n: n.t)
        if not nodes:
            raise InputError(f"the demonstration of {sc.world}/{sc.seed} made no mission node")
        views = _held_out_arrays(sim, world, cfg)
        return Recording(
            node_rgb=np.stack([rgb[n.id] for n in nodes]),
            node_gt=np.stack([gt[n.id] for n in nodes]),
            node_labels=np.concatenate([np.asarray(n.labels, np.float32) for n in nodes]),
            node_n_segments=np.array([len(n.labels) for n in nodes], dtype=np.int32),
            node_checksum=np.array([checks[n.id] for n in nodes], dtype=np.int64),
            view_rgb=views["view_rgb"],
            view_gt=views["view_gt"],
            horizon_row=best_horizon_row(demo_gts),
        )
    finally:
        pipe.close()
        sim.close()


def record_world(
    cfg: WVNConfig,
    world: str,
    seed: int,
    cache_dir: Path,
    log: Callable[[str], None] | None = None,
) -> tuple[Recording, str]:
    """The recording of ``world`` / ``seed`` (cached under ``cache_dir``) and its key."""
    key = settings_key(recording_settings(cfg, world, seed))
    path = cache_dir / f"record_{world}_s{seed}_{key}.npz"

    def build() -> dict[str, NDArray[Any]]:
        rec = _drive(_recording_config(cfg, world, seed))
        out = {k: np.asarray(getattr(rec, k)) for k in Recording.KEYS}
        return out

    a = _cached(path, Recording.KEYS, build, log)
    rec = Recording(
        **{k: a[k] for k in Recording.KEYS if k != "horizon_row"}, horizon_row=int(a["horizon_row"])
    )
    return rec, key


def view_settings(cfg: WVNConfig, world: str, seed: int) -> dict[str, Any]:
    """Everything the held-out views of ``world`` / ``seed`` depend on: the world, the renderer,
    the camera and the robot (not the demonstration)."""
    d = config_to_dict(cfg)
    sim = {k: v for k, v in d["sim"].items() if k not in ("world", "seed")}
    return {"world": world, "seed": int(seed), "sim": sim, "camera": d["camera"],
            "robot": d["robot"], "input_size": d["backbone"]["input_size"]}  # fmt: skip


VIEW_KEYS = ("view_rgb", "view_gt")


def _held_out_arrays(sim: Simulator, world: World, cfg: WVNConfig) -> dict[str, NDArray[Any]]:
    """``view_rgb`` and ``view_gt`` of ``world``'s held-out views, rendered by ``sim``."""
    from wvn.sim.operator import held_out_views

    views = [sim.render_from(T) for T in held_out_views(world, cfg.robot.base_to_ground)]
    return {
        "view_rgb": np.stack([v.rgb for v in views]),
        "view_gt": np.stack([v.gt for v in views]),
    }


def _render_views(cfg: WVNConfig) -> dict[str, NDArray[Any]]:
    from wvn.sim.simulator import Simulator
    from wvn.sim.worlds import build_world

    world = build_world(cfg.sim.world, cfg.sim.seed, cfg.sim)
    sim = Simulator(world, cfg)
    try:
        return _held_out_arrays(sim, world, cfg)
    finally:
        sim.close()


def render_views(
    cfg: WVNConfig,
    world: str,
    seed: int,
    cache_dir: Path,
    log: Callable[[str], None] | None = None,
) -> tuple[dict[str, NDArray[Any]], str]:
    """The held-out views (``view_rgb``, ``view_gt``) of ``world`` / ``seed`` without driving it
    (cached under ``cache_dir``) and their key: the test frames of a seed the learner never saw."""
    key = settings_key(view_settings(cfg, world, seed))
    path = cache_dir / f"views_{world}_s{seed}_{key}.npz"
    return _cached(
        path, VIEW_KEYS, lambda: _render_views(_recording_config(cfg, world, seed)), log
    ), key


# --- stage 2: features --------------------------------------------------------------------------


def backbone_settings(cfg: WVNConfig, random_init: bool) -> dict[str, Any]:
    """The backbone settings the features depend on."""
    b = config_to_dict(cfg)["backbone"]
    keep = (
        "name",
        "weights",
        "input_size",
        "layers",
        "feature_stride",
        "padding",
        "image_standardize",
        "image_statistics",
    )
    return {**{k: b[k] for k in keep}, "random_init": bool(random_init)}


def _extractor(cfg: WVNConfig, random_init: bool) -> Any:
    from wvn.features.backbones import build_backbone
    from wvn.features.extractor import FeatureExtractor

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)  # the random-weight control is the same network every time
        backbone = build_backbone(cfg.backbone, random_init=random_init)
    return FeatureExtractor(cfg.backbone, cfg.segmentation, backbone=backbone)


def _features_of_world(
    rec: Recording,
    cfg: WVNConfig,
    random_init: bool,
    unseen: Sequence[dict[str, NDArray[Any]]] = (),
) -> SegmentData:
    """Features of the recording's nodes and views, then of the ``unseen`` seeds' views."""
    from wvn.sim.terrain import GT_TRAVERSABLE, GT_UNKNOWN

    ex = _extractor(cfg, random_init)
    rows, kind = _Rows(), []
    offsets = np.concatenate([[0], np.cumsum(rec.node_n_segments)])
    images = [
        (FRAME_NODE, i, rgb, g)
        for i, (rgb, g) in enumerate(zip(rec.node_rgb, rec.node_gt, strict=False))
    ]
    images += [
        (FRAME_VIEW, i, rgb, g)
        for i, (rgb, g) in enumerate(zip(rec.view_rgb, rec.view_gt, strict=False))
    ]
    images += [
        (FRAME_UNSEEN, i, rgb, g)
        for v in unseen
        for i, (rgb, g) in enumerate(zip(v["view_rgb"], v["view_gt"], strict=False))
    ]
    with torch.inference_mode():
        for f, (k, i, rgb, g) in enumerate(images):
            out = ex(np.ascontiguousarray(rgb))
            seg = out.segments.numpy()
            n = out.n_segments
            if k == FRAME_NODE:
                if n != rec.node_n_segments[i] or _checksum(seg) != rec.node_checksum[i]:
                    raise CacheError(
                        f"node {i}: the segments differ from the recording's (segmentation not "
                        "deterministic, or the recording was made with other settings)"
                    )
                label = rec.node_labels[offsets[i] : offsets[i + 1]]
            else:
                label = np.zeros(n, np.float32)
            rows.add(out, label, g == GT_TRAVERSABLE, g != GT_UNKNOWN, f)
            kind.append(k)
    return rows.data(
        np.asarray(kind, np.int8), np.zeros(len(kind), np.int16), ("all",), int(rec.horizon_row)
    )


class _Rows:
    """Per-segment and per-frame arrays of :class:`SegmentData`, gathered one frame at a time."""

    def __init__(self) -> None:
        self.feats: list[NDArray[Any]] = []
        self.labels: list[NDArray[Any]] = []
        self.area: list[NDArray[Any]] = []
        self.counts: list[NDArray[Any]] = []
        self.frame: list[NDArray[Any]] = []
        self.pos: list[NDArray[Any]] = []
        self.neg: list[NDArray[Any]] = []

    def add(
        self,
        out: ExtractedFeatures,
        labels: NDArray[Any],
        trav: NDArray[np.bool_],
        valid: NDArray[np.bool_],
        index: int,
    ) -> None:
        """One frame: its extracted segments, their labels, and its pixel ground truth."""
        seg, n = out.segments.numpy(), out.n_segments
        self.feats.append(out.features.numpy().astype(np.float16))
        self.labels.append(labels)
        self.area.append(np.bincount(seg.ravel(), minlength=n)[:n].astype(np.float32))
        self.counts.append(segment_counts(seg, n, trav, valid))
        self.frame.append(np.full(n, index, np.int32))
        pos, neg = _row_counts(trav, valid)
        self.pos.append(pos)
        self.neg.append(neg)

    def data(
        self,
        kind: NDArray[np.int8],
        group: NDArray[np.int16],
        group_names: tuple[str, ...],
        horizon_row: int,
    ) -> SegmentData:
        return SegmentData(
            features=np.concatenate(self.feats),
            labels=np.concatenate(self.labels),
            area=np.concatenate(self.area),
            counts=np.concatenate(self.counts),
            frame=np.concatenate(self.frame),
            kind=kind,
            group=group,
            row_pos=np.stack(self.pos),
            row_neg=np.stack(self.neg),
            group_names=group_names,
            horizon_row=horizon_row,
        )


def featurize_world(
    cfg: WVNConfig,
    world: str,
    seed: int,
    cache_dir: Path,
    random_init: bool = False,
    log: Callable[[str], None] | None = None,
    test_seeds: Sequence[int] = (),
) -> SegmentData:
    """:class:`SegmentData` of ``world`` / ``seed`` with ``cfg``'s backbone, with the held-out
    views of each of ``test_seeds`` as ``unseen`` frames (every stage cached)."""
    rec, rkey = record_world(cfg, world, seed, cache_dir, log)
    views = [render_views(cfg, world, s, cache_dir, log) for s in test_seeds]
    parts = {"recording": rkey, "backbone": backbone_settings(cfg, random_init)}
    if views:
        parts["unseen"] = [k for _, k in views]
    key = settings_key(parts)
    tag = cfg.backbone.name + ("-random" if random_init else "")
    path = cache_dir / f"features_{world}_s{seed}_{tag}_{key}.npz"

    def build() -> dict[str, NDArray[Any]]:
        return _features_of_world(rec, cfg, random_init, [v for v, _ in views]).to_arrays()

    a = _cached(path, SegmentData.KEYS, build, log)
    return SegmentData.from_arrays(a)


def _features_of_rugd(root: Path, cfg: WVNConfig, random_init: bool) -> SegmentData:
    from wvn.eval.offline import load_frames, path_trapezoid
    from wvn.supervision.reprojection import segment_labels

    frames = load_frames("rugd", root)
    ex = _extractor(cfg, random_init)
    groups = list(dict.fromkeys(f.group for f in frames))
    h, w = cfg.backbone.input_size
    rows = _Rows()
    with torch.inference_mode():
        for i, f in enumerate(frames):
            out = ex(f.image)
            seg, n = out.segments.numpy(), out.n_segments
            S = (f.traversable & path_trapezoid(*f.traversable.shape)).astype(np.float32)
            S_small = cv2.resize(S, (w, h), interpolation=cv2.INTER_NEAREST)
            label = segment_labels(S_small, S_small > 0, seg, n)
            # half size: offline.py's
            rows.add(out, label, f.traversable[::2, ::2], f.valid[::2, ::2], i)
    return rows.data(
        np.full(len(frames), FRAME_VIEW, np.int8),
        np.array([groups.index(f.group) for f in frames], np.int16),
        tuple(groups),
        -1,
    )


def featurize_rugd(
    cfg: WVNConfig,
    root: Path,
    cache_dir: Path,
    random_init: bool = False,
    log: Callable[[str], None] | None = None,
) -> SegmentData:
    """:class:`SegmentData` of the RUGD frames under ``root`` with ``cfg``'s backbone (cached;
    key: the frame files' names and sizes, segmentation and backbone settings)."""
    if not root.is_dir():
        raise InputError(f"RUGD folder {root} does not exist")
    files = sorted(
        (p.relative_to(root).as_posix(), p.stat().st_size) for p in root.rglob("*") if p.is_file()
    )
    key = settings_key(
        {
            "files": files,
            "segmentation": config_to_dict(cfg)["segmentation"],
            "backbone": backbone_settings(cfg, random_init),
        }
    )
    tag = cfg.backbone.name + ("-random" if random_init else "")
    path = cache_dir / f"features_rugd_{tag}_{key}.npz"
    a = _cached(
        path, SegmentData.KEYS, lambda: _features_of_rugd(root, cfg, random_init).to_arrays(), log
    )
    return SegmentData.from_arrays(a)
