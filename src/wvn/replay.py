"""Replay a recorded run through the online loop (``wvn run LOG --out DIR``).

The log is a ROS 2 bag (MCAP or sqlite3) or a ROS 1 bag with standard messages on the topics of
:class:`~wvn.config.TopicsConfig`. Odometry samples (paired with the latest command) feed the
supervision; images (with the latest camera info and odometry pose) are predicted and become
mission nodes; the learner trains while the log plays. Writes overlays and ``metrics.json``.

The log and the output folder are checked before the heavy modules (torch, the backbone) load, so
that a wrong path is reported at once.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from wvn.config import LimitsConfig, ReplayConfig, TopicsConfig, WVNConfig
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

if TYPE_CHECKING:
    from wvn.pipeline import WVNPipeline

__all__ = ["ReplayStats", "empty_reason", "open_log", "prepare_output", "replay"]


@dataclass
class ReplayStats:
    """Counters of one replay, written to ``metrics.json``."""

    images: int = 0
    odometry: int = 0
    mission_nodes: int = 0
    supervised_nodes: int = 0
    learning_steps: int = 0
    skipped_images: dict[str, int] = field(default_factory=dict)
    rejected_inputs: dict[str, int] = field(default_factory=dict)
    pixel_accuracy: list[float] = field(default_factory=list)
    auroc: list[float] = field(default_factory=list)
    overlays: list[str] = field(default_factory=list)

    def skip(self, reason: str) -> None:
        self.skipped_images[reason] = self.skipped_images.get(reason, 0) + 1

    def reject(self, reason: str) -> None:
        self.rejected_inputs[reason] = self.rejected_inputs.get(reason, 0) + 1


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


def prepare_output(out_dir: str | Path) -> Path:
    """Create the output folder (parents too); raise :class:`InputError` if that is impossible."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"the output folder {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output folder {out}: {exc}") from exc
    return out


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
    if stats.pixel_accuracy:
        parts.append(f"pixel acc vs log GT (last 10)={np.mean(stats.pixel_accuracy[-10:]):.2f}")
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


def replay(
    log: str | Path,
    out_dir: str | Path,
    cfg: WVNConfig | None = None,
    pipeline: WVNPipeline | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Replay ``log`` through a fresh pipeline (or ``pipeline``), writing results under ``out_dir``.

    The log and the output folder are validated before the pipeline (and its model) is built.
    With ``progress``, a bar on stderr counts the log's images (frames), with the log time, the
    learning steps, the skipped frames and, when the log has ground truth, the pixel accuracy of
    the last 10 predictions against it.

    Returns the metrics dictionary that is also written to ``out_dir/metrics.json``; it counts
    the inputs that were refused (``rejected_inputs``, ``skipped_images``), the undecodable
    messages skipped (``skipped_messages``) and those dropped for their size
    (``oversized_messages``, per topic).

    Raises:
        LogError: the log is absent, unreadable, or lacks a topic that is not set empty.
        InputError: ``out_dir`` exists and is not a folder, or cannot be created.
    """
    cfg = cfg or WVNConfig()
    reader = open_log(log, cfg.topics, cfg.limits)
    out = prepare_output(out_dir)
    # the heavy modules load once the inputs are known to be good
    from wvn.pipeline import WVNPipeline

    pipe = pipeline or WVNPipeline(cfg)
    rc = cfg.replay
    bar = _progress_bar(reader.counts.get(cfg.topics.image, 0), progress)
    stats = ReplayStats()
    T_base_cam = np.asarray(cfg.camera.T_base_cam, dtype=np.float64).reshape(4, 4)
    camera: CameraInfo | None = None
    pose: NDArray[np.float64] | None = None
    command = np.zeros(6)
    pending_gt: dict[float, NDArray[np.uint8]] = {}
    last_pred: tuple[float, Any, NDArray[np.uint8]] | None = None
    overlay = _PendingOverlay(out)
    t0 = time.perf_counter()
    if rc.learning == "thread":
        pipe.start_learning()
    try:
        for ev in reader:
            if isinstance(ev, TransformEvent):
                if ev.parent == cfg.topics.base_frame and ev.child == cfg.topics.camera_frame:
                    T_base_cam = ev.T
                    if camera is not None:
                        camera = CameraInfo(camera.K, camera.height, camera.width, T_base_cam)
            elif isinstance(ev, CameraInfoEvent):
                try:
                    camera = CameraInfo(ev.K, ev.height, ev.width, T_base_cam)
                except InputError as exc:
                    stats.reject(type(exc).__name__ + ": " + str(exc).split(":")[0])
            elif isinstance(ev, CommandEvent):
                command = ev.twist
            elif isinstance(ev, OdometryEvent):
                try:
                    pipe.add_proprioception(ev.t, ev.T_world_base, ev.twist, command)
                    pose = ev.T_world_base
                    stats.odometry += 1
                except InputError as exc:
                    stats.reject(type(exc).__name__ + ": " + str(exc).split(":")[0])
            elif isinstance(ev, GroundTruthEvent):
                if last_pred is not None and abs(last_pred[0] - ev.t) < 1e-6:
                    acc, roc = _gt_metrics(
                        last_pred[1].traversability, last_pred[1].traversable, ev.mask
                    )
                    stats.pixel_accuracy.append(acc)
                    stats.auroc.append(roc)
                    overlay.add_ground_truth(ev.t, ev.mask)
                else:
                    pending_gt[ev.t] = ev.mask
            elif isinstance(ev, ImageEvent):
                bar.update(1)
                steps = stats.learning_steps if rc.learning == "sync" else pipe.learner.steps
                bar.set_postfix_str(_postfix(stats, ev.t, steps), refresh=False)
                if camera is None:
                    stats.skip("no camera info yet")
                    continue
                if pose is None:
                    stats.skip("no odometry yet")
                    continue
                try:
                    result = pipe.add_image(ev.t, ev.image, camera, pose)
                except InputError as exc:
                    stats.skip(str(exc).split(":")[0])
                    continue
                stats.images += 1
                if result.mission_node is not None:
                    stats.mission_nodes += 1
                if rc.learning == "sync":
                    stats.learning_steps += len(pipe.train(rc.steps_per_image))
                pred = result.prediction
                last_pred = (ev.t, pred, ev.image)
                gt = pending_gt.pop(ev.t, None)
                if gt is not None:
                    acc, roc = _gt_metrics(pred.traversability, pred.traversable, gt)
                    stats.pixel_accuracy.append(acc)
                    stats.auroc.append(roc)
                if (
                    rc.overlay_every
                    and stats.images % rc.overlay_every == 0
                    and len(stats.overlays) < rc.max_overlays
                ):
                    overlay.flush()
                    overlay.hold(ev.t, f"overlay_{stats.images:05d}.png", ev.image, pred, gt)
                    stats.overlays.append(overlay.name)
        overlay.flush()
    finally:
        bar.close()
        reader.close()
        if rc.learning == "thread":
            pipe.stop_learning()
            stats.learning_steps = pipe.learner.steps
    metrics: dict[str, Any] = {
        "log": str(log),
        "images": stats.images,
        "odometry_samples": stats.odometry,
        "mission_nodes": len(pipe.mission_graph),
        "supervised_mission_nodes": sum(1 for n in pipe.mission_graph.nodes() if n.supervised),
        "learning_steps": stats.learning_steps if rc.learning == "sync" else pipe.learner.steps,
        "threshold": float(pipe.learner.threshold),
        "skipped_images": stats.skipped_images,
        "rejected_inputs": stats.rejected_inputs,
        "skipped_messages": reader.skipped,
        "oversized_messages": dict(reader.oversized),
        "wall_seconds": time.perf_counter() - t0,
        "overlays": stats.overlays,
    }
    if stats.pixel_accuracy:
        metrics["pixel_accuracy"] = float(np.mean(stats.pixel_accuracy))
        finite = [a for a in stats.auroc if np.isfinite(a)]
        metrics["auroc"] = float(np.mean(finite)) if finite else None
        metrics["ground_truth_frames"] = len(stats.pixel_accuracy)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    pipe.save(out / "checkpoint.pt")
    return metrics
