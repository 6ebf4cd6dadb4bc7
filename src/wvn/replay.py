"""Replay a recorded run through the online loop (``wvn run LOG --out DIR``).

The log is a ROS 2 bag (MCAP or sqlite3) or a ROS 1 bag with standard messages on the topics of
:class:`~wvn.config.TopicsConfig`. Odometry samples (paired with the latest command) feed the
supervision; images (with the latest camera info and odometry pose) are predicted and become
mission nodes; the learner trains while the log plays. Writes overlays and ``metrics.json``.

The log and the output folder are checked before the heavy modules (torch, the backbone) load, so
that a wrong path is reported at once.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from wvn.config import LimitsConfig, ReplayConfig, TopicsConfig, ViewConfig, WVNConfig
from wvn.errors import InputError
from wvn.geometry import CameraInfo
from wvn.io import (
    CameraInfoEvent,
    CommandEvent,
    GroundTruthEvent,
    ImageEvent,
    OdometryEvent,
    TransformEvent,
    read_log,
)
from wvn.io.bag import DEFAULT_REQUIRED, LogReader
from wvn.io.messages import Event
from wvn.paths import prepare_output

if TYPE_CHECKING:
    from wvn.pipeline import WVNPipeline
    from wvn.view import Outputs

__all__ = [
    "ReplayStats",
    "empty_reason",
    "mission_config",
    "open_log",
    "prepare_output",
    "replay",
]


@dataclass
class ReplayStats:
    """Counters of one replay, written to ``metrics.json`` (bounded: running sums, not lists)."""

    images: int = 0
    odometry: int = 0
    mission_nodes: int = 0
    supervised_nodes: int = 0
    learning_steps: int = 0
    skipped_images: dict[str, int] = field(default_factory=dict)
    rejected_inputs: dict[str, int] = field(default_factory=dict)
    ground_truth_frames: int = 0
    accuracy_sum: float = 0.0
    auroc_sum: float = 0.0
    auroc_frames: int = 0
    """Ground-truth frames with a finite AUROC (both classes present)."""
    recent_accuracy: list[float] = field(default_factory=list)
    """Pixel accuracy of the last 10 ground-truth frames (the progress bar shows their mean)."""
    overlays: list[str] = field(default_factory=list)

    def skip(self, reason: str) -> None:
        _count(self.skipped_images, reason)

    def reject(self, reason: str) -> None:
        _count(self.rejected_inputs, reason)

    def add_ground_truth(self, accuracy: float, roc: float) -> None:
        """Count one frame compared with the log's ground truth."""
        self.ground_truth_frames += 1
        self.accuracy_sum += accuracy
        self.recent_accuracy = [*self.recent_accuracy[-9:], accuracy]
        if np.isfinite(roc):
            self.auroc_sum += roc
            self.auroc_frames += 1

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ReplayStats:
        """Counters stored by :meth:`to_json`.

        Raises:
            InputError: unknown or missing counters.
        """
        try:
            return cls(**data)
        except TypeError as exc:
            raise InputError(f"malformed replay counters in the mission store: {exc}") from exc


MAX_REASONS = 50
"""Distinct reasons a replay counts apart; the others are counted under ``"other"``."""


def _count(counts: dict[str, int], reason: str) -> None:
    key = reason if reason in counts or len(counts) < MAX_REASONS else "other"
    counts[key] = counts.get(key, 0) + 1


def _gt_metrics(
    traversability: NDArray[np.float32], mask: NDArray[np.bool_], gt_mono8: NDArray[np.uint8]
) -> tuple[float, float]:
    """Pixel accuracy and AUROC against a log's mono8 ground truth (255 / 0 / 128 unknown)."""
    from wvn.eval.metrics import auroc, pixel_accuracy

    valid = gt_mono8 != 128
    gt = gt_mono8 == 255
    acc = pixel_accuracy(mask, gt, valid)
    labels = gt[valid]
    roc = (
        auroc(traversability[valid], labels) if labels.any() and not labels.all() else float("nan")
    )
    return float(acc), float(roc)


def open_log(
    log: str | Path, topics: TopicsConfig, limits: LimitsConfig | None = None
) -> LogReader:
    """Open and validate ``log`` (path, topics, message types) without reading its messages.

    A role whose topic name is empty is not read, and not required.
    """
    required = tuple(role for role in DEFAULT_REQUIRED if getattr(topics, role))
    return read_log(log, topics, required=required, on_error="skip", limits=limits)


def empty_reason(metrics: dict[str, Any], cfg: ReplayConfig) -> str | None:
    """Why a replay's result is empty, in one line; ``None`` when it learned and kept its input.

    Empty: no learning step was made, or more than ``cfg.max_skipped_fraction`` of the log's
    images were skipped (the reasons and their counts are named).
    """
    skipped: dict[str, int] = metrics["skipped_images"]
    n_skipped = sum(skipped.values())
    total = metrics["images"] + n_skipped
    if total == 0:
        return "the log has no image on the image topic; nothing was learned"
    if n_skipped > cfg.max_skipped_fraction * total:
        why = ", ".join(f"{reason}: {n}" for reason, n in sorted(skipped.items()))
        return (
            f"skipped {n_skipped} of {total} images (more than replay.max_skipped_fraction="
            f"{cfg.max_skipped_fraction:g}): {why}"
        )
    if metrics["learning_steps"] == 0:
        return (
            f"no learning step in {metrics['images']} images "
            f"({metrics['supervised_mission_nodes']} supervised mission nodes); the checkpoint "
            "is untrained"
        )
    return None


def _progress_bar(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        disable=not enabled,
        desc="wvn run",
        unit="frame",
        dynamic_ncols=True,
    )


def _postfix(stats: ReplayStats, t: float, steps: int) -> str:
    """Progress bar text: log time, learning steps, skipped frames, accuracy against log GT."""
    parts = [f"log t={t:.1f} s", f"learning steps={steps}"]
    n_skipped = sum(stats.skipped_images.values())
    if n_skipped:
        parts.append(f"skipped={n_skipped}")
    if stats.recent_accuracy:
        parts.append(f"pixel acc vs log GT (last 10)={np.mean(stats.recent_accuracy):.2f}")
    return ", ".join(parts)


class _PendingOverlay:
    """The overlay of the latest due image, held until its ground truth (which a log writes after
    the image at the same stamp) has come or the next overlay is due."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.name = ""
        self._held: tuple[float, NDArray[np.uint8], Any, NDArray[np.uint8] | None] | None = None

    def hold(
        self, t: float, name: str, image: NDArray[np.uint8], pred: Any, gt: NDArray[np.uint8] | None
    ) -> None:
        """Hold the overlay of ``image`` (mono8 ``gt`` if already known) for writing as ``name``."""
        self.name, self._held = name, (t, image, pred, gt)

    def add_ground_truth(self, t: float, mask: NDArray[np.uint8]) -> None:
        """Mono8 ground truth at ``t``: completes and writes the held overlay if it matches."""
        if self._held is not None and abs(self._held[0] - t) < 1e-6:
            self._held = (*self._held[:3], mask)
            self.flush()

    def flush(self) -> None:
        """Write the held overlay (with a ground-truth panel when it has one)."""
        if self._held is None:
            return
        from wvn.eval.visualize import gt_from_mono8, overlay_panel, write_png

        t, image, pred, mask = self._held
        gt = None if mask is None else gt_from_mono8(mask)
        title = f"log time {t:.2f} s"
        panel = overlay_panel(
            image, pred.traversability, pred.confidence, gt, pred.threshold, title
        )
        write_png(self.out / self.name, panel)
        self._held = None


@dataclass
class _Stream:
    """What the log has said so far that later events need (stored with each snapshot)."""

    T_base_cam: NDArray[np.float64]
    camera: CameraInfo | None = None
    pose: NDArray[np.float64] | None = None
    command: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))
    pending_gt: dict[float, NDArray[np.uint8]] = field(default_factory=dict)
    """Ground truth that came before its image, by stamp (older than the newest image: dropped,
    as no image can match it any more)."""

    def to_arrays(self) -> dict[str, NDArray[Any]]:
        arrays: dict[str, NDArray[Any]] = {"T_base_cam": self.T_base_cam, "command": self.command}
        if self.camera is not None:
            cam = self.camera
            arrays["camera_K"] = cam.K
            arrays["camera_size"] = np.array([cam.height, cam.width], np.int64)
            arrays["camera_T_base_cam"] = cam.T_base_cam
        if self.pose is not None:
            arrays["pose"] = self.pose
        stamps = sorted(self.pending_gt)
        arrays["gt_stamps"] = np.array(stamps, np.float64)
        for i, t in enumerate(stamps):
            arrays[f"gt_{i}"] = self.pending_gt[t]
        return arrays

    @classmethod
    def from_arrays(cls, arrays: dict[str, NDArray[Any]]) -> _Stream:
        """Rebuild what :meth:`to_arrays` returned.

        Raises:
            InputError: missing or malformed arrays.
        """
        try:
            stream = cls(np.asarray(arrays["T_base_cam"], np.float64).reshape(4, 4))
            stream.command = np.asarray(arrays["command"], np.float64).reshape(6)
            if "camera_K" in arrays:
                h, w = (int(v) for v in arrays["camera_size"])
                stream.camera = CameraInfo(arrays["camera_K"], h, w, arrays["camera_T_base_cam"])
            if "pose" in arrays:
                stream.pose = np.asarray(arrays["pose"], np.float64).reshape(4, 4)
            for i, t in enumerate(arrays["gt_stamps"].tolist()):
                stream.pending_gt[float(t)] = np.asarray(arrays[f"gt_{i}"], np.uint8)
        except (KeyError, ValueError, TypeError) as exc:
            raise InputError(f"malformed replay state in the mission store: {exc!r}") from exc
        return stream


class _Replayer:
    """Feeds a log's events to a pipeline, counting what it does; snapshots the mission before
    an image when one is due (``persistence.snapshot_every`` s of log time)."""

    def __init__(
        self, pipe: WVNPipeline, out: Path, bar: Any, stats: ReplayStats, stream: _Stream
    ) -> None:
        self.pipe, self.cfg, self.bar = pipe, pipe.cfg, bar
        self.stats, self.stream = stats, stream
        self.overlay = _PendingOverlay(out)
        self.last_pred: tuple[float, Any] | None = None
        self.events = 0
        """Events of the log consumed so far (handled or skipped at resume)."""
        self.log_counts: dict[str, int] = {}
        self.wall_before = 0.0
        """Wall seconds of the earlier runs of a resumed mission."""
        self.outputs: Outputs | None = None
        """The live view and the MCAP of the outputs (``view``), when asked for."""

    def handle(self, ev: Event) -> None:
        if isinstance(ev, ImageEvent):
            if self.pipe.snapshot_due(ev.t):
                self.snapshot(ev.t)
            self._image(ev)
        elif isinstance(ev, TransformEvent):
            self._transform(ev)
        elif isinstance(ev, CameraInfoEvent):
            try:
                self.stream.camera = CameraInfo(ev.K, ev.height, ev.width, self.stream.T_base_cam)
            except InputError as exc:
                self.stats.reject(type(exc).__name__ + ": " + str(exc).split(":")[0])
        elif isinstance(ev, CommandEvent):
            self.stream.command = ev.twist
        elif isinstance(ev, OdometryEvent):
            self._odometry(ev)
        elif isinstance(ev, GroundTruthEvent):
            self._ground_truth(ev)
        self.events += 1

    def _transform(self, ev: TransformEvent) -> None:
        topics, st = self.cfg.topics, self.stream
        if ev.parent == topics.base_frame and ev.child == topics.camera_frame:
            st.T_base_cam = ev.T
            if st.camera is not None:
                st.camera = CameraInfo(st.camera.K, st.camera.height, st.camera.width, ev.T)

    def _odometry(self, ev: OdometryEvent) -> None:
        try:
            score = self.pipe.add_proprioception(
                ev.t, ev.T_world_base, ev.twist, self.stream.command
            )
            self.stream.pose = ev.T_world_base
            self.stats.odometry += 1
        except InputError as exc:
            self.stats.reject(type(exc).__name__ + ": " + str(exc).split(":")[0])
            return
        if self.outputs:
            self.outputs.score(ev.t, score)

    def _ground_truth(self, ev: GroundTruthEvent) -> None:
        last = self.last_pred
        if last is not None and abs(last[0] - ev.t) < 1e-6:
            pred = last[1]
            acc, roc = _gt_metrics(pred.traversability, pred.traversable, ev.mask)
            self.stats.add_ground_truth(acc, roc)
            self.overlay.add_ground_truth(ev.t, ev.mask)
        else:
            self.stream.pending_gt[ev.t] = ev.mask

    def _image(self, ev: ImageEvent) -> None:
        stats, st, rc = self.stats, self.stream, self.cfg.replay
        self.bar.update(1)
        steps = stats.learning_steps if rc.learning == "sync" else self.pipe.learner.steps
        self.bar.set_postfix_str(_postfix(stats, ev.t, steps), refresh=False)
        st.pending_gt = {t: m for t, m in st.pending_gt.items() if t >= ev.t - 1e-6}
        if st.camera is None:
            stats.skip("no camera info yet")
            return
        if st.pose is None:
            stats.skip("no odometry yet")
            return
        try:
            result = self.pipe.add_image(ev.t, ev.image, st.camera, st.pose)
        except InputError as exc:
            stats.skip(str(exc).split(":")[0])
            return
        stats.images += 1
        if result.mission_node is not None:
            stats.mission_nodes += 1
        if rc.learning == "sync":
            stats.learning_steps += len(self.pipe.train(rc.steps_per_image))
        pred = result.prediction
        self.last_pred = (ev.t, pred)
        if self.outputs:
            self._send(ev, pred)
        gt = st.pending_gt.pop(ev.t, None)
        if gt is not None:
            acc, roc = _gt_metrics(pred.traversability, pred.traversable, gt)
            stats.add_ground_truth(acc, roc)
        if (
            rc.overlay_every
            and stats.images % rc.overlay_every == 0
            and len(stats.overlays) < rc.max_overlays
        ):
            self.overlay.flush()
            self.overlay.hold(ev.t, f"overlay_{stats.images:05d}.png", ev.image, pred, gt)
            stats.overlays.append(self.overlay.name)

    def _send(self, ev: ImageEvent, pred: Any) -> None:
        """The prediction to the view and the MCAP, with the graphs when they are due."""
        from wvn.view import graph_view

        out, st = self.outputs, self.stream
        assert out is not None and st.camera is not None and st.pose is not None
        out.image(ev.t, 0, ev.image, pred, st.camera, st.pose)
        if out.graphs_due(ev.t):
            out.graphs(ev.t, graph_view(self.pipe, self.cfg))

    def snapshot(self, t: float | None, wall: float = 0.0, done: bool = False) -> None:
        """Persist the mission with the position in the log (the held overlay is written first:
        its ground truth, which follows its image at the same stamp, has come by now)."""
        self.overlay.flush()
        progress = {
            "events": self.events,
            "done": done,
            "log_counts": self.log_counts,
            "stats": self.stats.to_json(),
            "wall_seconds": self.wall_before + wall,
        }
        self.pipe.snapshot(progress, self.stream.to_arrays(), mission_t=t)

    def restore(self, progress: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> int:
        """Take back a snapshot's progress; returns the events to skip in the log."""
        try:
            self.stats = ReplayStats.from_json(progress["stats"])
            self.wall_before = float(progress["wall_seconds"])
            events = int(progress["events"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed replay progress in the mission store: {exc!r}") from exc
        self.stream = _Stream.from_arrays(arrays)
        return events


def mission_config(out_dir: str | Path) -> WVNConfig:
    """The configuration of the mission persisted in ``out_dir``.

    Raises:
        MissionStoreError: no mission there, or not a readable one.
    """
    from wvn.mission_store import MissionStore

    store = MissionStore.open(out_dir)
    try:
        return store.config()
    finally:
        store.close()


def _check_same_log(stored: dict[str, Any], reader: LogReader, out: Path) -> None:
    """Raise :class:`InputError` unless ``reader`` is the log the mission in ``out`` replayed."""
    counts = stored.get("log_counts")
    if counts != reader.counts:
        raise InputError(
            f"--resume: {reader.path} is not the log the mission in {out} was replaying "
            f"(messages per topic {reader.counts}, the mission's log had {counts})"
        )


def _check_same_config(cfg: WVNConfig, stored: WVNConfig, out: Path) -> None:
    """Raise :class:`InputError` naming the keys where ``cfg`` differs from the mission's."""
    from wvn.config import config_to_dict

    a, b = config_to_dict(cfg), config_to_dict(stored)
    keys = [
        f"{sec}.{k}"
        for sec in a
        if sec != "view"  # where the outputs are shown is not the mission's
        for k in a[sec]
        if a[sec][k] != b.get(sec, {}).get(k)
    ]
    if keys:
        raise InputError(
            f"--resume continues the mission in {out} with its own configuration; the one given "
            f"differs in {', '.join(keys[:8])} (drop the configuration options, or start a new "
            "--out)"
        )


def _open_pipeline(
    out: Path, cfg: WVNConfig | None, pipeline: WVNPipeline | None, resume: bool
) -> WVNPipeline:
    """The pipeline of a new mission persisted in ``out``, or the resumed one."""
    from wvn.mission_store import STORE_NAME, has_mission
    from wvn.pipeline import WVNPipeline

    if not resume:
        if has_mission(out):
            raise InputError(
                f"the output folder {out} holds a mission ({STORE_NAME}) already: continue it "
                "with --resume, or choose a new --out"
            )
        pipe = pipeline or WVNPipeline(cfg or WVNConfig())
        pipe.persist(out, auto=False)
        return pipe
    if pipeline is not None:
        raise InputError("replay(resume=True) builds the pipeline from the mission store")
    pipe = WVNPipeline.resume(out, auto=False)
    if cfg is not None:
        _check_same_config(cfg, pipe.cfg, out)
    return pipe


def replay(
    log: str | Path,
    out_dir: str | Path,
    cfg: WVNConfig | None = None,
    pipeline: WVNPipeline | None = None,
    progress: bool = False,
    resume: bool = False,
    view: ViewConfig | None = None,
) -> dict[str, Any]:
    """Replay ``log`` through a fresh pipeline (or ``pipeline``), writing results under ``out_dir``.

    The log and the output folder are validated before the pipeline (and its model) is built.
    With ``progress``, a bar on stderr counts the log's images (frames), with the log time, the
    learning steps, the skipped frames and, when the log has ground truth, the pixel accuracy of
    the last 10 predictions against it.

    The mission is persisted in ``out_dir/mission.db`` (:mod:`wvn.mission_store`): a snapshot
    before the first image, then every ``persistence.snapshot_every`` s of log time, and one at
    the end. With ``resume`` the mission persisted there continues from its last snapshot: the
    log is read from the event that snapshot was taken at, with the mission's configuration
    (``cfg``, if given, must equal it, ``view`` aside), so the result is that of an
    uninterrupted run.

    ``view`` (default: the configuration's) sends the predictions, the score and the graphs
    to rerun (``view.backend``) and, with ``view.mcap``, writes them as an MCAP bag in
    ``out_dir/outputs`` (``outputs_2``, ... for each resumed run): :mod:`wvn.view`.

    Returns the metrics dictionary that is also written to ``out_dir/metrics.json``; it counts
    the inputs that were refused (``rejected_inputs``, ``skipped_images``), the undecodable
    messages skipped (``skipped_messages``) and those dropped for their size
    (``oversized_messages``, per topic).

    Raises:
        LogError: the log is absent, unreadable, or lacks a topic that is not set empty.
        InputError: ``out_dir`` exists and is not a folder, or cannot be created; it holds a
            mission already (without ``resume``), or it is another log's or configuration's
            (with ``resume``).
        MissionStoreError: no mission to resume in ``out_dir``, or a damaged one.
    """
    log_cfg = mission_config(out_dir) if resume else cfg or WVNConfig()
    reader = open_log(log, log_cfg.topics, log_cfg.limits)
    out = prepare_output(out_dir)
    pipe = _open_pipeline(out, cfg, pipeline, resume)
    cfg = pipe.cfg
    bar = _progress_bar(reader.counts.get(cfg.topics.image, 0), progress)
    T_base_cam = np.asarray(cfg.camera.T_base_cam, dtype=np.float64).reshape(4, 4)
    run = _Replayer(pipe, out, bar, ReplayStats(), _Stream(T_base_cam))
    run.log_counts = dict(reader.counts)
    skip = 0
    if resume:
        _check_same_log(pipe.resumed_progress, reader, out)
        skip = run.restore(pipe.resumed_progress, pipe.resumed_arrays)
    t0 = time.perf_counter()
    run.outputs = _open_outputs(cfg, view, out)
    if cfg.replay.learning == "thread":
        pipe.start_learning()
    try:
        for ev in reader:
            if run.events < skip:
                run.events += 1
                if isinstance(ev, ImageEvent):
                    bar.update(1)
                continue
            run.handle(ev)
        run.overlay.flush()
    finally:
        bar.close()
        reader.close()
        run.outputs.close()
        if cfg.replay.learning == "thread":
            pipe.stop_learning()
            run.stats.learning_steps = pipe.learner.steps
    stats = run.stats
    if cfg.replay.learning == "thread":
        stats.learning_steps = pipe.learner.steps
    run.snapshot(pipe.mission_time, time.perf_counter() - t0, done=True)
    metrics = _metrics(log, pipe, stats, reader, run.wall_before + time.perf_counter() - t0)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    pipe.save(out / "checkpoint.pt")
    return metrics


def _open_outputs(cfg: WVNConfig, view: ViewConfig | None, out: Path) -> Outputs:
    """The view and MCAP sinks of a replay; the MCAP goes to the first free ``out/outputs*``."""
    from wvn.view import open_outputs

    mcap = out / "outputs"
    k = 2
    while mcap.exists():
        mcap, k = out / f"outputs_{k}", k + 1
    return open_outputs(cfg, "wvn_run", mcap, view)


def _metrics(
    log: str | Path, pipe: WVNPipeline, stats: ReplayStats, reader: LogReader, wall: float
) -> dict[str, Any]:
    """The ``metrics.json`` of a replay."""
    metrics: dict[str, Any] = {
        "log": str(log),
        "images": stats.images,
        "odometry_samples": stats.odometry,
        "mission_nodes": len(pipe.mission_graph),
        "supervised_mission_nodes": sum(1 for n in pipe.mission_graph.nodes() if n.supervised),
        "learning_steps": stats.learning_steps,
        "threshold": float(pipe.learner.threshold),
        "skipped_images": stats.skipped_images,
        "rejected_inputs": stats.rejected_inputs,
        "skipped_messages": reader.skipped,
        "oversized_messages": dict(reader.oversized),
        "wall_seconds": wall,
        "overlays": stats.overlays,
    }
    if stats.ground_truth_frames:
        metrics["pixel_accuracy"] = stats.accuracy_sum / stats.ground_truth_frames
        metrics["auroc"] = stats.auroc_sum / stats.auroc_frames if stats.auroc_frames else None
        metrics["ground_truth_frames"] = stats.ground_truth_frames
    return metrics
