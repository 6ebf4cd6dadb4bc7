"""Replay a recorded run through the online loop (``wvn run LOG --out DIR``).

The log is a ROS 2 bag (MCAP or sqlite3) or a ROS 1 bag with standard messages on the topics of
:class:`~wvn.config.TopicsConfig`. Odometry samples (paired with the latest command) feed the
supervision; images (with the latest camera info and odometry pose) are predicted and become
mission nodes; the learner trains while the log plays. Writes overlays and ``metrics.json``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wvn.config import WVNConfig
from wvn.errors import InputError
from wvn.eval.metrics import auroc, pixel_accuracy
from wvn.eval.visualize import overlay_panel, write_png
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
from wvn.pipeline import WVNPipeline

__all__ = ["ReplayStats", "replay"]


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
    valid = gt_mono8 != 128
    gt = gt_mono8 == 255
    acc = pixel_accuracy(mask, gt, valid)
    labels = gt[valid]
    roc = (
        auroc(traversability[valid], labels) if labels.any() and not labels.all() else float("nan")
    )
    return float(acc), float(roc)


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


def replay(
    log: str | Path,
    out_dir: str | Path,
    cfg: WVNConfig | None = None,
    pipeline: WVNPipeline | None = None,
) -> dict[str, Any]:
    """Replay ``log`` through a fresh pipeline (or ``pipeline``), writing results under ``out_dir``.

    Returns the metrics dictionary that is also written to ``out_dir/metrics.json``; it counts
    the inputs that were refused (``rejected_inputs``, ``skipped_images``), the undecodable
    messages skipped (``skipped_messages``) and those dropped for their size
    (``oversized_messages``, per topic).

    Raises:
        InputError: ``out_dir`` exists and is not a folder, or cannot be created.
    """
    cfg = cfg or WVNConfig()
    out = prepare_output(out_dir)
    pipe = pipeline or WVNPipeline(cfg)
    rc = cfg.replay
    stats = ReplayStats()
    T_base_cam = np.asarray(cfg.camera.T_base_cam, dtype=np.float64).reshape(4, 4)
    camera: CameraInfo | None = None
    pose: NDArray[np.float64] | None = None
    command = np.zeros(6)
    pending_gt: dict[float, NDArray[np.uint8]] = {}
    last_pred: tuple[float, Any, NDArray[np.uint8]] | None = None
    t0 = time.perf_counter()
    if rc.learning == "thread":
        pipe.start_learning()
    try:
        reader = read_log(log, cfg.topics, on_error="skip", limits=cfg.limits)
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
                else:
                    pending_gt[ev.t] = ev.mask
            elif isinstance(ev, ImageEvent):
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
                    name = f"overlay_{stats.images:05d}.png"
                    write_png(
                        out / name,
                        overlay_panel(
                            ev.image, pred.traversability, pred.confidence, threshold=pred.threshold
                        ),
                    )
                    stats.overlays.append(name)
    finally:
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
