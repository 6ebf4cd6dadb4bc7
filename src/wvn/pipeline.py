"""The orchestrating pipeline: the small public API of wvn.

:class:`WVNPipeline` owns one instance of each box of the paper's block diagram (feature
extraction, traversability score generation, supervision graph, mission graph, learner) and wires
them as in Fig. 2: proprioception feeds the score and the supervision graph; each image is
featurised and predicted, and every ``d_mis`` becomes a mission node that triggers the
reprojection of the footprint track into all mission images in range.

Example:
    >>> from wvn import WVNPipeline, preset
    >>> pipe = WVNPipeline(preset("realtime"))                       # doctest: +SKIP
    >>> pipe.add_proprioception(t, T_world_base, v_measured, v_command)  # doctest: +SKIP
    >>> out = pipe.add_image(t, rgb, camera, T_world_base)             # doctest: +SKIP
    >>> out.prediction.traversability.shape == rgb.shape[:2]          # doctest: +SKIP
"""

from __future__ import annotations

import atexit
import logging
import threading
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from wvn.config import WVNConfig, config_to_dict, load_config_dict
from wvn.errors import CheckpointError, ConfigError, InputError
from wvn.features.extractor import ExtractedFeatures, FeatureExtractor, resize_image
from wvn.geometry import CameraInfo, check_image, check_pose, check_vector
from wvn.graphs import MissionGraph, MissionNode, SupervisionGraph
from wvn.learning import Batch, Learner, StepResult
from wvn.learning.checkpoint import load_checkpoint, save_checkpoint
from wvn.learning.threshold import calibration_mask
from wvn.supervision import TraversabilityScorer, footprint_track, segment_labels
from wvn.supervision.reach import far_ground_segments, ground_distance
from wvn.supervision.reprojection import AuxiliaryImage, update_auxiliary_images
from wvn.supervision.volume import VolumeLabels, depth_points

if TYPE_CHECKING:
    from wvn.mission_store import MissionStore, SnapshotInfo

__all__ = ["ImageResult", "Prediction", "WVNPipeline"]

log = logging.getLogger(__name__)

_LIVE: weakref.WeakSet[WVNPipeline] = weakref.WeakSet()
"""Pipelines whose background graph worker must stop before the interpreter exits (a daemon
thread killed inside OpenCV or numpy code aborts the process)."""


@atexit.register
def _stop_workers() -> None:
    for pipe in list(_LIVE):
        pipe._stop_graph_worker(timeout=2.0)


@dataclass
class Prediction:
    """Dense traversability for one image, at the resolution the image was given.

    Attributes:
        traversability: ``(H, W)`` float32 in ``[0, 1]``.
        confidence: ``(H, W)`` float32 in ``[0, 1]`` (1: like what the robot walked on).
        traversable: ``(H, W)`` bool, the thresholded mask.
        threshold: the threshold used for ``traversable``.
        segments: ``(h, w)`` int64 segment ids at the model input size.
        segment_traversability: ``(n,)`` per-segment traversability.
        segment_confidence: ``(n,)`` per-segment confidence.
    """

    traversability: NDArray[np.float32]
    confidence: NDArray[np.float32]
    traversable: NDArray[np.bool_]
    threshold: float
    segments: NDArray[np.int64]
    segment_traversability: NDArray[np.float32]
    segment_confidence: NDArray[np.float32]


@dataclass
class ImageResult:
    """What :meth:`WVNPipeline.add_image` did with one image."""

    prediction: Prediction
    mission_node: MissionNode | None
    """The mission node created from this image, or ``None`` when the robot moved < ``d_mis``."""
    relabelled: int
    """Number of mission nodes whose labels were updated by the graph interaction."""


def _upsample(values: NDArray[np.float32], size: tuple[int, int]) -> NDArray[np.float32]:
    """``(h, w)`` -> ``size`` bilinear (OpenCV's half-pixel centres)."""
    h, w = size
    if values.shape == (h, w):
        return values
    return np.asarray(cv2.resize(values, (w, h), interpolation=cv2.INTER_LINEAR), np.float32)


class WVNPipeline:
    """Online self-supervised traversability estimation (the whole loop of the paper).

    Thread model: the caller's thread feeds data and predicts; the learner may train in its own
    background thread (:meth:`start_learning`), sampling mission nodes concurrently.
    """

    def __init__(
        self, cfg: WVNConfig | None = None, extractor: FeatureExtractor | None = None
    ) -> None:
        self.cfg = cfg if cfg is not None else WVNConfig()
        torch.manual_seed(self.cfg.learning.seed)
        if self.cfg.runtime.opencv_threads is not None:
            cv2.setNumThreads(self.cfg.runtime.opencv_threads)
        self._set_threads()
        self.extractor = extractor or FeatureExtractor(
            self.cfg.backbone,
            self.cfg.segmentation,
            parallel_segmentation=self.cfg.runtime.parallel_segmentation,
        )
        self.scorer = TraversabilityScorer(self.cfg.score)
        self.supervision_graph = SupervisionGraph(self.cfg.graph)
        self.mission_graph = MissionGraph(self.cfg.graph)
        self.learner = Learner(self.cfg, self.extractor.feature_dim, self._batch_source)
        self._samples_drawn = 0  # mission nodes handed to the learner (``learning.max_epochs``)
        self._next_id = 0
        self._ground: tuple[bytes, NDArray[np.float64]] | None = None  # (camera key, distances)
        self._clock = _Clock(self.cfg.limits.max_time_jump)
        self.track_restarts = 0
        """Footprint tracks restarted by a pose jump beyond ``limits.max_pose_jump``."""
        self._lock = threading.Lock()
        # background graph interaction: the newest pose waiting to be processed
        self._graph_cv = threading.Condition()
        self._graph_pending: NDArray[np.float64] | None = None
        self._graph_images: list[tuple[MissionNode, NDArray[np.uint8]]] = []
        self._graph_busy = False
        self._graph_thread: threading.Thread | None = None
        self._graph_stop = False
        self._graph_error: BaseException | None = None
        # set while no add_image/predict runs: background work waits for it (inference first)
        self._inference_idle = threading.Event()
        self._inference_idle.set()
        self._inferring = 0
        self.relabelled_total = 0
        """Mission nodes relabelled so far by the graph interaction (inline or background)."""
        self.graph_interactions = 0
        """Graph interactions run so far (one per mission node inline; fewer in the background
        when requests coalesce)."""
        self.store: MissionStore | None = None
        """The mission store snapshots go to (:meth:`persist`, :meth:`resume`), if any."""
        self._auto_snapshot = False
        self._last_snapshot_t: float | None = None
        self.resumed_progress: dict[str, Any] = {}
        """The caller's progress stored with the snapshot :meth:`resume` continued from."""
        self.resumed_arrays: dict[str, NDArray[Any]] = {}
        """The caller's arrays stored with that snapshot."""

    # ------------------------------------------------------------------ inputs
    def _check_pose(self, T_world_base: object) -> NDArray[np.float64]:
        pose = check_pose(T_world_base, "T_world_base")
        bound = self.cfg.limits.max_position
        if np.abs(pose[:3, 3]).max() > bound:
            raise InputError(
                f"T_world_base is beyond limits.max_position={bound:g} m: translation "
                f"{pose[:3, 3].tolist()} m"
            )
        return pose

    def _check_twist(self, v: object, name: str) -> NDArray[np.float64]:
        twist = _planar_twist(v, name)
        lim = self.cfg.limits
        speed = float(np.hypot(twist[0], twist[1]))
        if speed > lim.max_speed:
            raise InputError(
                f"{name} is beyond limits.max_speed={lim.max_speed:g} m/s: planar speed "
                f"{speed:.6g} m/s"
            )
        if abs(twist[2]) > lim.max_yaw_rate:
            raise InputError(
                f"{name} is beyond limits.max_yaw_rate={lim.max_yaw_rate:g} rad/s: yaw rate "
                f"{twist[2]:.6g} rad/s"
            )
        return twist

    def _restart_track_after_jump(self, pose: NDArray[np.float64]) -> None:
        """An odometry reset (a jump beyond ``limits.max_pose_jump``) restarts the footprint
        track, so that no footprint ribbon spans the jump."""
        nodes = self.supervision_graph.nodes()
        if not nodes:
            return
        jump = float(np.linalg.norm(pose[:3, 3] - nodes[-1].T_world_base[:3, 3]))
        if jump > self.cfg.limits.max_pose_jump:
            log.warning(
                "base pose jumped %.3g m (limits.max_pose_jump=%g m): footprint track restarted",
                jump,
                self.cfg.limits.max_pose_jump,
            )
            self.supervision_graph.reset()
            self.track_restarts += 1

    @property
    def mission_time(self) -> float | None:
        """Time of the latest proprioceptive sample taken, s (``None`` before the first)."""
        return self._clock.last

    @property
    def reproject_range(self) -> float:
        g = self.cfg.graph
        return g.reproject_range if g.reproject_range is not None else g.n_sup * g.d_sup

    def add_proprioception(
        self, t: float, T_world_base: object, v_measured: object, v_command: object
    ) -> float:
        """Feed one proprioceptive sample; returns the traversability score ``tau`` in ``[0, 1]``.

        Args:
            t: time, s (non-decreasing).
            T_world_base: ``(4, 4)`` robot pose.
            v_measured: measured base twist, ``(3,)`` (vx, vy, wz) or ``(6,)`` (linear, angular).
            v_command: commanded base twist, same layout.

        Raises:
            InputError: NaN/inf values, wrong shapes, a non-numeric time or one going backwards,
                values beyond ``cfg.limits`` (speed, yaw rate, position, a forward time jump not
                yet confirmed). Nothing is updated then.
        """
        pose = self._check_pose(T_world_base)
        v_meas = self._check_twist(v_measured, "v_measured")
        v_cmd = self._check_twist(v_command, "v_command")
        t = self._clock.check(t)
        score = self.scorer.update(t, v_cmd, v_meas)
        self._restart_track_after_jump(pose)
        added = self.supervision_graph.add(t, pose, score)
        self._clock.commit(t)
        smoother = self.scorer.smoother
        if smoother is not None and (added or smoother.span > 2.0 * smoother.lag):
            self.supervision_graph.revise(*self.scorer.smoothed_scores())
        return score

    def add_image(
        self,
        t: float,
        image: object,
        camera: CameraInfo | None,
        T_world_base: object,
        depth: object | None = None,
        extracted: ExtractedFeatures | None = None,
    ) -> ImageResult:
        """Feed one camera frame: predict it and, every ``d_mis``, store it as a mission node.

        Args:
            t: capture time, s.
            image: ``(H, W, 3)`` uint8 RGB at the camera's native size (``camera.height x width``).
            camera: intrinsics and extrinsic of the camera that took ``image``.
            T_world_base: ``(4, 4)`` robot pose at capture time.
            depth: optional ``(H, W)`` z-depth of the same view, m (not finite or <= 0: no
                return). With ``graph.swept_volume`` a mission node made from this frame is
                labelled by the volume the robot later sweeps, not by the reprojected footprint.
            extracted: the features of this very image from :meth:`extract`, computed ahead
                (e.g. in another thread while the learner trains); ``None`` extracts them here.
                The result is the same either way.

        Raises:
            InputError: a corrupt/empty/oversized image, a missing camera info, a size mismatch
                with the camera info, a depth image of another size, a bad pose or timestamp,
                ``extracted`` of another image or another backbone. No state changes then.
        """
        rgb = check_image(image, max_pixels=self.cfg.limits.max_image_pixels)
        if camera is None:
            raise InputError("camera info is missing: add_image needs the CameraInfo of the image")
        if rgb.shape[:2] != (camera.height, camera.width):
            raise InputError(
                f"image is {rgb.shape[1]}x{rgb.shape[0]} but camera info says "
                f"{camera.width}x{camera.height}"
            )
        depth_m = _check_depth(depth, rgb.shape[:2])
        pose = self._check_pose(T_world_base)
        t = _check_time(t)
        if extracted is not None:
            self._check_extracted(extracted, rgb)
        self._begin_inference()
        try:
            if extracted is None:
                extracted = self.extractor(rgb)
            prediction = self._predict_extracted(extracted, rgb.shape[:2])
            node: MissionNode | None = None
            relabelled = 0
            if self.mission_graph.should_add(pose):
                h, w = self.cfg.backbone.input_size
                cam = camera.scaled(h, w)
                background = self.cfg.runtime.graph_interaction == "background"
                # in the background the JPEG is encoded by the graph worker, off this path
                node = self._make_node(t, pose, cam, extracted, encode_image=not background)
                self._observe(extracted)
                self.mission_graph.add(node)
                if depth_m is not None and self.cfg.graph.swept_volume:
                    self.mission_graph.set_relabel_state(node, self._volume_labels(node, depth_m))
                if background:
                    image = extracted.image if self.cfg.graph.keep_images else None
                    if image is rgb:  # not resized: the caller may reuse its buffer
                        image = image.copy()
                    self._request_labels(pose, (node, image) if image is not None else None)
                else:
                    relabelled = self._update_labels(pose)
        finally:
            self._end_inference()
        if self._auto_snapshot and self.snapshot_due(t):
            self.snapshot(mission_t=t)
        return ImageResult(prediction=prediction, mission_node=node, relabelled=relabelled)

    def add_labelled_image(
        self, image: object, supervision: object, touched: object | None = None, t: float = 0.0
    ) -> MissionNode:
        """Offline path: store an image with a given auxiliary supervision image ``S``.

        Args:
            image: ``(H, W, 3)`` uint8 RGB.
            supervision: ``(H, W)`` float in ``[0, 1]``: the score of each pixel the robot (or a
                human mask) says something about.
            touched: ``(H, W)`` bool, which pixels carry supervision; default ``supervision > 0``.

        Returns:
            The mission node, labelled by the per-segment mean of ``S`` (untouched segments 0).
        """
        rgb = check_image(image, max_pixels=self.cfg.limits.max_image_pixels)
        S = np.asarray(supervision, dtype=np.float32)
        if S.shape != rgb.shape[:2]:
            raise InputError(f"supervision must have shape {rgb.shape[:2]}, got {S.shape}")
        if not np.all(np.isfinite(S)) or S.min() < 0.0 or S.max() > 1.0:
            raise InputError("supervision must be finite and lie in [0, 1]")
        mask = S > 0 if touched is None else np.asarray(touched, dtype=bool)
        if mask.shape != S.shape:
            raise InputError(f"touched must have shape {S.shape}, got {mask.shape}")
        extracted = self.extractor(rgb)
        size = self.cfg.backbone.input_size
        S_small = cv2.resize(S, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
        m_small = (
            cv2.resize(mask.astype(np.uint8), (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
            > 0
        )
        labels = segment_labels(S_small, m_small, extracted.segments.numpy(), extracted.n_segments)
        node = self._make_node(t, np.eye(4), None, extracted, labels=labels)
        self._observe(extracted)
        self.mission_graph.add(node)
        self.mission_graph.freeze(node)
        return node

    def extract(self, image: object) -> ExtractedFeatures:
        """Segments and per-segment features of an ``(H, W, 3)`` RGB image, for
        :meth:`add_image`'s ``extracted``. Changes no state: it may run in another thread while
        this pipeline learns or takes other frames (e.g. the next frame's features computed
        while the learner trains on the last one); calls run one at a time.

        Raises:
            InputError: a corrupt, empty or oversized image.
        """
        rgb = check_image(image, max_pixels=self.cfg.limits.max_image_pixels)
        self._set_threads()
        return self.extractor(rgb)

    def _check_extracted(self, ex: object, rgb: NDArray[np.uint8]) -> None:
        """Raise unless ``ex`` is this extractor's output for image ``rgb``."""
        if not isinstance(ex, ExtractedFeatures):
            raise InputError(
                f"extracted must be the ExtractedFeatures of WVNPipeline.extract, got "
                f"{type(ex).__name__}"
            )
        n, dim = ex.n_segments, self.extractor.feature_dim
        if tuple(ex.features.shape) != (n, dim) or ex.segments.shape != ex.image.shape[:2]:
            raise InputError(
                f"extracted features are {tuple(ex.features.shape)} on segments of shape "
                f"{tuple(ex.segments.shape)}; this pipeline's backbone gives ({n}, {dim}) on the "
                f"image's {ex.image.shape[:2]}: were they extracted by another pipeline?"
            )
        if not np.array_equal(ex.image, resize_image(rgb, self.cfg.backbone.input_size)):
            raise InputError(
                "extracted features are not of this image: pass WVNPipeline.extract(image) of the "
                "same image, or extracted=None"
            )

    # ------------------------------------------------------------------ prediction
    def predict(self, image: object) -> Prediction:
        """Dense traversability, confidence and traversable mask of an ``(H, W, 3)`` RGB image."""
        rgb = check_image(image, max_pixels=self.cfg.limits.max_image_pixels)
        self._begin_inference()
        try:
            return self._predict_extracted(self.extractor(rgb), rgb.shape[:2])
        finally:
            self._end_inference()

    def _predict_extracted(self, ex: ExtractedFeatures, size: tuple[int, int]) -> Prediction:
        out = self.learner.predict(self.extractor.normalize(ex.features))
        trav_seg = out.traversability.float().cpu()
        conf_seg = out.confidence.float().cpu()
        # the extractor's labels lie in [0, n): a plain lookup paints them
        seg = ex.segments.numpy()
        trav_full = _upsample(trav_seg.numpy()[seg], size)
        conf_full = _upsample(conf_seg.numpy()[seg], size)
        threshold = float(out.threshold)
        # score >= threshold is traversable (the ROC rule; for the anomaly objective the learner
        # reports the confidence as traversability with threshold 0.5)
        mask = trav_full >= threshold
        return Prediction(
            traversability=trav_full,
            confidence=conf_full,
            traversable=mask,
            threshold=threshold,
            segments=ex.segments.numpy(),
            segment_traversability=trav_seg.numpy(),
            segment_confidence=conf_seg.numpy(),
        )

    # ------------------------------------------------------------------ learning
    def train(self, steps: int) -> list[StepResult]:
        """Run ``steps`` learning steps in the caller's thread (skipping when no valid node yet)."""
        results = []
        for _ in range(steps):
            r = self.learner.step()
            if r is not None:
                results.append(r)
        return results

    def start_learning(self) -> None:
        """Start the background learning thread."""
        self.learner.start()

    def stop_learning(self) -> None:
        """Stop the background learning thread (waits for the current step)."""
        self.learner.stop()

    def pause_learning(self) -> None:
        self.learner.pause()

    def resume_learning(self) -> None:
        self.learner.resume()

    def reset(self) -> None:
        """Forget the mission and the learned model (the configuration stays)."""
        self.flush()
        self.learner.reset()
        self.scorer.reset()
        self.supervision_graph.reset()
        self._clock = _Clock(self.cfg.limits.max_time_jump)
        self.mission_graph = MissionGraph(self.cfg.graph)
        self._samples_drawn = 0

    def _observe(self, ex: ExtractedFeatures) -> None:
        """Feed the feature statistics with a new mission image until learning starts."""
        std = self.extractor.standardizer
        if std is None:
            return
        if self.learner.steps > 0:
            std.freeze()
        else:
            std.observe(ex.features)

    def epochs_spent(self) -> bool:
        """Whether learning waits for new supervised nodes: ``learning.max_epochs`` samples per
        node that has been valid are drawn (``False`` before the first batch, and always
        without the bound)."""
        budget = self.cfg.learning.max_epochs
        if budget is None or self._samples_drawn == 0:
            return False
        return self._samples_drawn >= budget * self.mission_graph.num_ever_valid

    def _batch_source(self, k: int, rng: np.random.Generator) -> Batch | None:
        self._yield_to_inference()
        if self.epochs_spent():
            return None
        nodes = self.mission_graph.sample(k, rng)
        if not nodes:
            return None
        self._samples_drawn += len(nodes)
        feats = torch.cat([n.features.float() for n in nodes])
        labels = torch.cat([torch.as_tensor(n.labels, dtype=torch.float32) for n in nodes])
        fraction = self.cfg.learning.calibration_fraction
        held_out = None
        if fraction > 0:
            masks = [calibration_mask(n.id, len(n.labels), fraction) for n in nodes]
            held_out = np.concatenate(masks)
        ignored = None
        known = any(n.far_ground is not None for n in nodes)
        if self.cfg.learning.far_ground == "ignored" and known:
            ignored = np.concatenate([_known_far_ground(n) for n in nodes])
        return Batch(
            features=self.extractor.normalize(feats),
            labels=labels,
            held_out=held_out,
            ignored=ignored,
        )

    # ------------------------------------------------------------------ graphs
    def _make_node(
        self,
        t: float,
        pose: NDArray[np.float64],
        camera: CameraInfo | None,
        ex: ExtractedFeatures,
        labels: NDArray[np.float32] | None = None,
        encode_image: bool = True,
    ) -> MissionNode:
        T_world_cam = pose @ camera.T_base_cam if camera is not None else np.eye(4)
        K = camera.K if camera is not None else np.eye(3)
        keep = self.cfg.graph.keep_images and encode_image
        self._next_id += 1
        return MissionNode(
            id=self._next_id - 1,
            t=t,
            T_world_base=pose,
            T_world_cam=T_world_cam,
            K=K,
            segments=ex.segments.numpy(),
            features=ex.features.half(),
            labels=labels if labels is not None else np.zeros(ex.n_segments, dtype=np.float32),
            image=self._encode_image(ex.image) if keep else None,
            far_ground=self._far_ground(ex, camera),
        )

    def _far_ground(
        self, ex: ExtractedFeatures, camera: CameraInfo | None
    ) -> NDArray[np.bool_] | None:
        """The segments of ``ex`` that are ground beyond the footprints' reach
        (:mod:`wvn.supervision.reach`); ``None`` without a camera."""
        if camera is None:
            return None
        seg = ex.segments.numpy()
        key = b"".join(
            (camera.K.tobytes(), camera.T_base_cam.tobytes(), np.array(seg.shape).tobytes())
        )
        if self._ground is None or self._ground[0] != key:  # one camera: computed once
            distance = ground_distance(
                camera.K, camera.T_base_cam, self.cfg.robot.base_to_ground, seg.shape
            )
            self._ground = (key, distance)
        return far_ground_segments(seg, self._ground[1], self.reproject_range, ex.n_segments)

    def _encode_image(self, rgb: NDArray[np.uint8]) -> bytes:
        quality = [cv2.IMWRITE_JPEG_QUALITY, self.cfg.graph.jpeg_quality]
        _, jpeg = cv2.imencode(".jpg", rgb[..., ::-1], quality)
        return bytes(jpeg.tobytes())

    def _set_threads(self) -> None:
        """Apply ``runtime.num_threads`` to the calling thread (torch's setting is per thread
        once the thread has run a parallel region; a new thread starts from the last value set)."""
        n = self.cfg.runtime.num_threads
        if n is not None and torch.get_num_threads() != n:
            torch.set_num_threads(n)

    def _begin_inference(self) -> None:
        self._set_threads()
        with self._lock:
            self._inferring += 1
            self._inference_idle.clear()

    def _end_inference(self) -> None:
        with self._lock:
            self._inferring -= 1
            if self._inferring == 0:
                self._inference_idle.set()

    def _yield_to_inference(self) -> None:
        """In a background thread: wait (bounded) until no inference runs."""
        timeout = self.cfg.runtime.yield_to_inference_s
        if timeout > 0:
            self._inference_idle.wait(timeout)

    def _request_labels(
        self,
        pose: NDArray[np.float64],
        image: tuple[MissionNode, NDArray[np.uint8]] | None = None,
    ) -> None:
        """Queue the graph interaction at ``pose`` (and the JPEG encoding of a new node's
        ``image``) for the background worker.

        Requests coalesce: a worker that fell behind processes only the newest pose, which
        reprojects the whole current track and so covers the earlier ones; every image is encoded.
        """
        with self._graph_cv:
            if self._graph_error is not None:
                err, self._graph_error = self._graph_error, None
                raise RuntimeError("background graph interaction failed") from err
            self._graph_pending = pose
            if image is not None:
                self._graph_images.append(image)
            if self._graph_thread is None or not self._graph_thread.is_alive():
                self._graph_thread = threading.Thread(
                    target=self._graph_worker, name="wvn-graph", daemon=True
                )
                self._graph_thread.start()
                _LIVE.add(self)
            self._graph_cv.notify_all()

    def _graph_worker(self) -> None:
        self._set_threads()
        while True:
            with self._graph_cv:
                while self._graph_pending is None and not self._graph_stop:
                    self._graph_cv.wait()
                if self._graph_pending is None:  # stopping, nothing left to do
                    return
                pose, self._graph_pending = self._graph_pending, None
                images, self._graph_images = self._graph_images, []
                self._graph_busy = True
            try:
                for node, rgb in images:  # before the interaction, which may freeze them
                    self.mission_graph.set_image(node, self._encode_image(rgb))
                self._update_labels(pose, background=True)
            except Exception as exc:  # reported by the next request or flush
                log.exception("background graph interaction failed")
                with self._graph_cv:
                    self._graph_error = exc
            finally:
                with self._graph_cv:
                    self._graph_busy = False
                    self._graph_cv.notify_all()

    def _stop_graph_worker(self, timeout: float = 5.0) -> None:
        """Let the graph worker finish what is pending, then end it."""
        with self._graph_cv:
            self._graph_stop = True
            self._graph_cv.notify_all()
            thread = self._graph_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        with self._graph_cv:
            self._graph_thread = None
            self._graph_stop = False

    def close(self) -> None:
        """Stop the background threads (learner, graph worker; pending labels are finished
        first). The pipeline stays usable: they start again when needed."""
        self.stop_learning()
        self._stop_graph_worker()

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until the background graph interaction has labelled every mission node added so
        far (returns at once with ``runtime.graph_interaction="inline"``).

        Returns:
            ``False`` if ``timeout`` s passed first.

        Raises:
            RuntimeError: the background graph interaction raised (its error is the cause).
        """
        with self._graph_cv:
            done = self._graph_cv.wait_for(
                lambda: self._graph_pending is None and not self._graph_busy, timeout
            )
            if self._graph_error is not None:
                err, self._graph_error = self._graph_error, None
                raise RuntimeError("background graph interaction failed") from err
            return done

    def _update_labels(self, pose: NDArray[np.float64], background: bool = False) -> int:
        """Graph interaction: relabel every mission node in range from the supervision track.

        Nodes made with a depth image (and ``graph.swept_volume``) are labelled by the volume the
        robot's body swept (:class:`~wvn.supervision.volume.VolumeLabels`); the others by the
        footprint track reprojected into them. Each footprint node keeps its auxiliary image
        ``S`` until frozen (:class:`AuxiliaryImage`): an interaction fills only the footprints new
        or scored lower since, for all nodes in one batch, and gives the same ``S`` as
        reprojecting the whole track. With ``background`` (the worker thread) it yields to
        inference before the reprojection and before each node.
        """
        self.graph_interactions += 1
        poses, scores = self.supervision_graph.track()
        if len(scores) < 2:
            return 0
        polygons, poly_scores = footprint_track(poses, scores, self.cfg.robot)
        h, w = self.cfg.backbone.input_size
        nodes = [
            n
            for n in self.mission_graph.nodes_in_range(pose[:3, 3], self.reproject_range)
            if n.segments is not None
        ]
        volumes = [(n, self.mission_graph.relabel_state(n)) for n in nodes]
        count = self._label_volumes(
            [(n, v) for n, v in volumes if isinstance(v, VolumeLabels)], poses, scores, background
        )
        nodes = [n for n, v in volumes if not isinstance(v, VolumeLabels)]
        if not nodes:
            self.relabelled_total += count
            self.mission_graph.freeze_out_of_range(pose[:3, 3], self.reproject_range)
            return count
        # Culling the polygons outside each view first changes no label (they paint no pixel)
        # and keeps the reprojection on its batched path: 3-5x faster on a forward camera.
        visible = _visible_polygons(
            polygons,
            np.stack([n.K for n in nodes]),
            np.stack([n.T_world_cam for n in nodes]),
            h,
            w,
        )
        seen = [(n, k) for n, k in zip(nodes, visible, strict=True) if k.any()]
        images = [self._auxiliary_image(n) for n, _ in seen]
        if background:
            self._yield_to_inference()
        update_auxiliary_images(
            images, [polygons[k] for _, k in seen], [poly_scores[k] for _, k in seen]
        )
        for (node, _), aux in zip(seen, images, strict=True):
            seg = node.segments
            if seg is None:
                continue
            if background:
                self._yield_to_inference()
            # segments the current track no longer reaches keep what an earlier track gave them
            # (on a curved path the oldest footprints in front of a node leave the ring buffer)
            labels, hit = aux.segment_labels(
                seg, node.features.shape[0], self.cfg.graph.min_coverage
            )
            if not hit.any():
                continue
            self.mission_graph.update_labels(
                node, np.where(hit, labels, node.labels).astype(np.float32)
            )
            count += 1
        self.mission_graph.freeze_out_of_range(pose[:3, 3], self.reproject_range)
        self.relabelled_total += count
        return count

    def _label_volumes(
        self,
        nodes: list[tuple[MissionNode, VolumeLabels]],
        poses: NDArray[np.float64],
        scores: NDArray[np.float64],
        background: bool,
    ) -> int:
        """Graph interaction for the nodes with depth: score their points by the swept volume of
        the track, then relabel the segments that hold any (others keep their labels)."""
        count = 0
        for node, volume in nodes:
            if background:
                self._yield_to_inference()
            volume.update(poses, scores, self.cfg.robot)
            seg = node.segments
            if seg is None:
                continue
            labels, hit = volume.segment_labels(
                seg, node.features.shape[0], self.cfg.graph.min_coverage
            )
            if hit.any():
                self.mission_graph.update_labels(
                    node, np.where(hit, labels, node.labels).astype(np.float32)
                )
                count += 1
        return count

    def _volume_labels(self, node: MissionNode, depth: NDArray[np.float32]) -> VolumeLabels:
        """The swept-volume labelling state of a new node: its depth points on a grid at the
        model input size."""
        h, w = self.cfg.backbone.input_size
        if depth.shape != (h, w):
            depth = np.asarray(
                cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST), dtype=np.float32
            )
        stride = self.cfg.graph.volume_stride
        pts, rows, cols = depth_points(depth, node.K, node.T_world_cam, stride)
        return VolumeLabels(pts, rows, cols)

    def _auxiliary_image(self, node: MissionNode) -> AuxiliaryImage:
        """The auxiliary image a mission node keeps between graph interactions (a new one at
        first, or when the configured size or overlap rule changed)."""
        aux = self.mission_graph.relabel_state(node)
        h, w = self.cfg.backbone.input_size
        overlap, keep = self.cfg.graph.overlap, self.cfg.graph.keep_footprints
        if not (
            isinstance(aux, AuxiliaryImage)
            and (aux.height, aux.width, aux.overlap, aux.keep) == (h, w, overlap, keep)
        ):
            aux = AuxiliaryImage(node.K, node.T_world_cam, h, w, overlap, keep=keep)
            self.mission_graph.set_relabel_state(node, aux)
        return aux

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> None:
        """Save model, threshold, confidence and feature statistics, and the configuration."""
        extra: dict[str, Any] = {"config": config_to_dict(self.cfg)}
        if self.extractor.standardizer is not None:
            extra["standardizer"] = self.extractor.standardizer.state_dict()
        save_checkpoint(path, self.learner, extra)

    def load(self, path: str | Path) -> None:
        """Load a checkpoint written by :meth:`save` into this pipeline (same feature backbone).

        Everything is checked before anything is replaced: on a :class:`CheckpointError` the
        pipeline keeps its model, threshold and statistics.
        """
        state = load_checkpoint(path)
        extra = state.get("extra")
        if not isinstance(extra, dict):
            raise CheckpointError(f"checkpoint {path} has no 'extra' mapping")
        saved_cfg = extra.get("config")
        if saved_cfg is not None:
            saved = _saved_config(saved_cfg, path)
            if (
                saved.backbone.name != self.cfg.backbone.name
                or saved.backbone.input_size != self.cfg.backbone.input_size
            ):
                raise CheckpointError(
                    f"checkpoint {path} was written for backbone {saved.backbone.name} at "
                    f"{saved.backbone.input_size}, this pipeline uses {self.cfg.backbone.name} at "
                    f"{self.cfg.backbone.input_size}"
                )
            written = (saved.backbone.image_standardize, saved.backbone.image_statistics)
            ours = (self.cfg.backbone.image_standardize, self.cfg.backbone.image_statistics)
            if written != ours:
                raise CheckpointError(
                    f"checkpoint {path} was written with backbone.image_standardize "
                    f"{written[0]} ({written[1]}), this pipeline uses {ours[0]} ({ours[1]}): its "
                    "heads read other features"
                )
        std = extra.get("standardizer")
        if std is not None:
            _check_standardizer(std, self.extractor.feature_dim, path)
        try:
            self.learner.load_state_dict(state["learner"])
        except CheckpointError as exc:
            raise CheckpointError(f"cannot restore {path}: {exc}") from exc
        if std is not None and self.extractor.standardizer is not None:
            self.extractor.standardizer.load_state_dict(std)

    # ------------------------------------------------------------------ mission persistence
    def persist(self, directory: str | Path, auto: bool = True) -> MissionStore:
        """Keep this mission in a crash-safe store in ``directory`` (docs/RELIABILITY.md).

        With ``auto``, :meth:`add_image` writes a snapshot every ``persistence.snapshot_every``
        s of image time (the first image included); otherwise call :meth:`snapshot`.

        Raises:
            MissionStoreError: ``directory`` already holds a mission (:meth:`resume` it), or
                the store cannot be created.
        """
        from wvn.mission_store import MissionStore

        self.store = MissionStore.create(directory, self.cfg)
        self._auto_snapshot = auto
        return self.store

    def snapshot_due(self, t: float) -> bool:
        """Whether a periodic snapshot is due at mission time ``t`` (``persistence``)."""
        every = self.cfg.persistence.snapshot_every
        if self.store is None or every <= 0:
            return False
        # a tolerance as for d_mis: stamps 1.01 and 2.01 s are 1 s apart, though not in floats
        return self._last_snapshot_t is None or t - self._last_snapshot_t >= every - 1e-9

    def snapshot(
        self,
        progress: dict[str, Any] | None = None,
        arrays: dict[str, NDArray[Any]] | None = None,
        mission_t: float | None = None,
    ) -> SnapshotInfo:
        """Write the whole mission to the store now, atomically (pending background labels are
        finished first), with the caller's JSON ``progress`` and ``arrays``.

        Raises:
            InputError: no store (call :meth:`persist` first).
            MissionStoreError: the store cannot be written; the previous snapshot stays.
        """
        if self.store is None:
            raise InputError("this pipeline has no mission store: call persist(DIR) first")
        self.flush()
        info = self.store.save(self, progress, arrays, mission_t)
        if mission_t is not None:
            self._last_snapshot_t = mission_t
        return info

    @classmethod
    def resume(cls, directory: str | Path, auto: bool = True) -> WVNPipeline:
        """The pipeline of the mission persisted in ``directory``, as of its last snapshot, with
        the store attached (snapshots go on; ``auto`` as in :meth:`persist`). What the caller
        stored with that snapshot is in :attr:`resumed_progress` and :attr:`resumed_arrays`.

        Raises:
            MissionStoreError: no mission there, no snapshot yet, or a damaged one.
        """
        from wvn.mission_store import MissionStore

        store = MissionStore.open(directory)
        try:
            pipe = cls(store.config())
            pipe.resumed_progress, pipe.resumed_arrays = store.load(pipe)
        except BaseException:
            store.close()
            raise
        pipe.store, pipe._auto_snapshot = store, auto
        return pipe

    def persistent_state(self) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
        """What the mission store keeps of this pipeline besides the learner and the mission
        graph: plain values (JSON) and arrays."""
        own: dict[str, Any] = {
            "next_id": self._next_id,
            "clock": [self._clock.last, self._clock.pending],
            "track_restarts": self.track_restarts,
            "relabelled_total": self.relabelled_total,
            "graph_interactions": self.graph_interactions,
            "last_snapshot_t": self._last_snapshot_t,
            "scorer": self.scorer.state(),
        }
        arrays = {f"supervision_{k}": v for k, v in self.supervision_graph.to_arrays().items()}
        std = self.extractor.standardizer
        if std is not None:
            st = std.state_dict()
            own["standardizer"] = {"n": st["n"], "count": st["count"]}
            for k in ("sum", "sq"):
                value = st[k]
                assert isinstance(value, torch.Tensor)
                arrays[f"standardizer_{k}"] = value.numpy()
        return own, arrays

    def restore_persistent_state(
        self, own: dict[str, Any], arrays: dict[str, NDArray[Any]]
    ) -> None:
        """Take back what :meth:`persistent_state` returned.

        Raises:
            InputError: missing or malformed entries.
        """
        try:
            last, pending = own["clock"]
            counters = [int(own[k]) for k in ("next_id", "track_restarts", "relabelled_total",
                                              "graph_interactions")]  # fmt: skip
            sup = {k: arrays[f"supervision_{k}"] for k in ("t", "poses", "scores", "t_last")}
            snap_t = own["last_snapshot_t"]
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed pipeline state: {exc!r}") from exc
        std = self.extractor.standardizer
        std_state: dict[str, torch.Tensor | int] | None = None
        if std is not None:
            try:
                std_state = {
                    "sum": torch.from_numpy(np.array(arrays["standardizer_sum"], np.float64)),
                    "sq": torch.from_numpy(np.array(arrays["standardizer_sq"], np.float64)),
                    "n": int(own["standardizer"]["n"]),
                    "count": int(own["standardizer"]["count"]),
                }
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(f"malformed feature statistics: {exc!r}") from exc
            _check_standardizer(std_state, self.extractor.feature_dim, "the mission store")
        self.scorer.restore(own["scorer"])
        self.supervision_graph.restore_arrays(sup)
        self._clock = _Clock(self.cfg.limits.max_time_jump)
        self._clock.last = None if last is None else float(last)
        self._clock.pending = None if pending is None else float(pending)
        self._next_id, self.track_restarts, self.relabelled_total, self.graph_interactions = (
            counters
        )
        self._last_snapshot_t = None if snap_t is None else float(snap_t)
        if std is not None and std_state is not None:
            std.load_state_dict(std_state)

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> WVNPipeline:
        """Build a pipeline with the configuration stored in a checkpoint, and load it."""
        state = load_checkpoint(path)
        extra = state.get("extra")
        cfg_dict = extra.get("config") if isinstance(extra, dict) else None
        if cfg_dict is None:
            raise CheckpointError(f"checkpoint {path} holds no configuration")
        pipe = cls(_saved_config(cfg_dict, path))
        pipe.load(path)
        return pipe


def _saved_config(data: object, path: str | Path) -> WVNConfig:
    """The configuration stored in a checkpoint, or :class:`CheckpointError`."""
    if not isinstance(data, dict):
        raise CheckpointError(f"checkpoint {path} holds a {type(data).__name__} as configuration")
    try:
        return load_config_dict(data)
    except ConfigError as exc:
        raise CheckpointError(f"checkpoint {path} holds an invalid configuration: {exc}") from exc


def _check_standardizer(state: object, feature_dim: int, path: str | Path) -> None:
    """Raise :class:`CheckpointError` unless ``state`` is feature statistics of ``feature_dim``."""
    ok = (
        isinstance(state, dict)
        and all(isinstance(state.get(k), torch.Tensor) for k in ("sum", "sq"))
        and all(isinstance(state.get(k), int) for k in ("n", "count"))
    )
    if not ok:
        raise CheckpointError(f"checkpoint {path} has malformed feature statistics")
    assert isinstance(state, dict)
    for k in ("sum", "sq"):
        if tuple(state[k].shape) != (feature_dim,):
            raise CheckpointError(
                f"checkpoint {path} has feature statistics {k} of shape {tuple(state[k].shape)}, "
                f"this pipeline's features have {feature_dim} channels"
            )


def _visible_polygons(
    polygons: NDArray[np.float64],
    K: NDArray[np.float64],
    T_world_cam: NDArray[np.float64],
    height: int,
    width: int,
    near: float = 0.05,
    margin: float = 1.0,
) -> NDArray[np.bool_]:
    """Which world polygons may paint a pixel of each of several camera views.

    A convex polygon whose vertices all lie outside one face of the view pyramid (the near plane
    ``z = near``, or an image border widened by ``margin`` px) cannot cover a pixel centre, so
    dropping it leaves :func:`~wvn.supervision.reproject_track` unchanged.

    Args:
        polygons: ``(M, P, 3)`` convex planar polygons in world.
        K: ``(k, 3, 3)`` intrinsics of ``height x width`` images (no skew assumed).
        T_world_cam: ``(k, 4, 4)`` poses of the optical frames.

    Returns:
        ``(k, M)`` bool, ``False`` where polygon ``m`` lies wholly outside view ``k``.
    """
    R = T_world_cam[:, :3, :3]
    t = T_world_cam[:, :3, 3]
    # camera coordinates of every vertex in every view: (k, M, P, 3)
    cam = np.einsum("kji,kmpj->kmpi", R, polygons[None] - t[:, None, None, :])
    x, y, z = cam[..., 0], cam[..., 1], cam[..., 2]
    uz = K[:, 0, 0, None, None] * x + K[:, 0, 1, None, None] * y + K[:, 0, 2, None, None] * z
    vz = K[:, 1, 1, None, None] * y + K[:, 1, 2, None, None] * z
    outside = (
        np.all(z < near, axis=2)
        | np.all(uz < -margin * z, axis=2)
        | np.all(uz > (width - 1 + margin) * z, axis=2)
        | np.all(vz < -margin * z, axis=2)
        | np.all(vz > (height - 1 + margin) * z, axis=2)
    )
    return ~outside


def _planar_twist(v: object, name: str) -> NDArray[np.float64]:
    arr = np.asarray(v, dtype=np.float64).reshape(-1)
    if arr.shape == (6,):
        arr = arr[[0, 1, 5]]
    return check_vector(arr, 3, name)


def _check_depth(depth: object | None, size: tuple[int, int]) -> NDArray[np.float32] | None:
    """``depth`` as ``(H, W)`` float32 matching the image ``size``, or ``None``."""
    if depth is None:
        return None
    try:
        d = np.asarray(depth, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise InputError(
            f"depth must be an (H, W) array of metres, got {type(depth).__name__}"
        ) from e
    if d.shape != size:
        raise InputError(f"depth must have the image's shape {size}, got {d.shape}")
    return d


def _check_time(t: object) -> float:
    """``t`` as a finite float, or :class:`InputError` naming what was given."""
    if isinstance(t, bool) or not isinstance(t, int | float | np.integer | np.floating):
        raise InputError(f"timestamp must be a number of seconds: got {type(t).__name__} {t!r}")
    tf = float(t)
    if not np.isfinite(tf):
        raise InputError(f"timestamp must be finite, got {t}")
    return tf


def _known_far_ground(node: MissionNode) -> NDArray[np.bool_]:
    """``node.far_ground``, or no segment far where it is unknown."""
    return node.far_ground if node.far_ground is not None else np.zeros(len(node.labels), bool)


class _Clock:
    """Guards the proprioceptive clock against a single forward glitch.

    A timestamp more than ``max_jump`` s after the last accepted one is refused, and remembered:
    when the next sample lies within ``max_jump`` after it, the clock really jumped and that
    sample is taken. Going backwards is left to the scorer and the supervision graph.
    """

    def __init__(self, max_jump: float) -> None:
        self.max_jump = max_jump
        self.last: float | None = None
        self.pending: float | None = None

    def check(self, t: object) -> float:
        tf = _check_time(t)
        if self.last is None or tf <= self.last + self.max_jump:
            return tf
        pending, self.pending = self.pending, tf
        if pending is not None and pending <= tf <= pending + self.max_jump:
            return tf
        raise InputError(
            f"timestamp jumped ahead by more than limits.max_time_jump={self.max_jump:g} s: "
            f"t={tf} is {tf - self.last:.6g} s after the last sample t={self.last}; it is taken "
            "once the next sample confirms the new clock"
        )

    def commit(self, t: float) -> None:
        """Record an accepted sample's time."""
        self.last = t
        self.pending = None
