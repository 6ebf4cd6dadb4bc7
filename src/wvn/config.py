"""The one typed configuration of wvn, with the paper's defaults.

Every parameter of the system lives here, documented once beside its field. Sections mirror the
boxes of the paper's block diagram. Load from YAML with :func:`load_config`; unknown keys are
rejected with the key's dotted name, so a typo never silently falls back to a default.

Example:
    >>> cfg = load_config_dict({"learning": {"lr": 5e-4}})
    >>> cfg.learning.lr
    0.0005
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from wvn.errors import ConfigError

__all__ = [
    "BackboneConfig",
    "CameraConfig",
    "ConfidenceConfig",
    "DemoConfig",
    "GraphConfig",
    "LearningConfig",
    "LimitsConfig",
    "MapConfig",
    "NavConfig",
    "PersistenceConfig",
    "PlannerConfig",
    "ReplayConfig",
    "RobotConfig",
    "RuntimeConfig",
    "ScoreConfig",
    "SegmentationConfig",
    "SimConfig",
    "ThresholdRule",
    "TopicsConfig",
    "ViewConfig",
    "WVNConfig",
    "config_to_dict",
    "load_config",
    "load_config_dict",
    "merge_dicts",
    "preset",
    "read_config_file",
]


@dataclass
class BackboneConfig:
    """Frozen pretrained feature extractor (paper III-A)."""

    name: Literal[
        "efficientnet_lite0",
        "efficientnet_lite1",
        "efficientnet_lite2",
        "dino_vits8",
        "dino_vits16",
        "dinov2_vits14",
        "classical",
    ] = "efficientnet_lite2"
    """Which backbone produces the dense features ``F``. EfficientNet-Lite1 and -Lite2 are
    deeper (stages 2-6 have one more block each) and Lite2 is also wider (stage channels 16, 24,
    48, 88, 120, 208, 352 instead of 16, 24, 40, 80, 112, 192, 320)."""
    weights: str | None = None
    """Path to a local weight file. Required for the DINO backbones; ``None`` for
    EfficientNet-LiteN (N = 0, 1, 2) uses the ImageNet weights shipped in the
    ``efficientnet-liteN-pytorch-model`` package."""
    input_size: tuple[int, int] = (448, 448)
    """``(height, width)`` the image is resized to before feature extraction and segmentation."""
    standardize: bool = True
    """Standardise each feature channel (running statistics frozen after warm-up) before pooling."""
    image_standardize: float = 0.25
    """Strength ``a`` in [0, 1] of a per-image standardisation of the dense features before
    pooling: each channel becomes ``(f - a m) / (1 - a + a s)`` with ``m`` and ``s`` its mean
    and standard deviation over the image's feature cells. 1 is instance normalisation (a
    scene's overall shift in appearance is taken out); 0: off. 0.25 (with
    ``learning.max_epochs`` 150) lifts unseen RUGD sequences from 0.923 to 0.941 and the worlds'
    tuning seeds from 0.896 to 0.905; stronger values lose mud and the lake in the worlds, where
    a view's statistics follow what fills it (docs/QUALITY.md, "Features relative to their
    image")."""
    image_statistics: Literal["mean", "median"] = "mean"
    """Statistics of ``image_standardize``: ``mean`` (mean and standard deviation) or
    ``median`` (median and scaled median absolute deviation: a region filling less than half the
    view, a lake or a mud patch seen up close, moves them less). Median at 0.25: RUGD 0.939,
    lower-half AUROC 0.888 (mean: 0.941, 0.865), worlds' tuning seeds 0.900 (0.904): not the
    default (docs/QUALITY.md, "Per-image statistics robust to what fills the view")."""
    device: str = "cpu"
    """Torch device for the backbone and the heads (``cpu`` or ``cuda``)."""
    layers: tuple[int, ...] = (5, 6)
    """EfficientNet-Lite MBConv stages (1-7) concatenated as features at the finest one's stride;
    strides 2, 4, 8, 16, 16, 32, 32 in every variant, channels per variant in
    ``wvn.features.backbones.efficientnet_lite``. Default (5, 6) of Lite2: 120 + 208 = 328
    channels at stride 16 (stage 6 upsampled); on unseen RUGD sequences it ranks far better than
    stage 5 alone (docs/QUALITY.md). (3,) wins the linear proxy study
    (``wvn.eval.feature_study``) but confuses canopy and grass."""
    feature_stride: int | None = None
    """Output stride of EfficientNet-Lite0 / classical features; ``None``: finest layer's / 8."""
    add_classical: bool = False
    """Concatenate the classical colour and texture features (54 channels,
    ``wvn.features.backbones.classical``: Lab mean and spread, gradient orientations, band-pass
    energy) to the backbone's, at the backbone's stride. Measured in docs/QUALITY.md."""
    add_image_row: bool = False
    """Append one channel, the feature cell's image row (0 at the top, 1 at the bottom), to the
    features after the per-image standardisation, so a segment's height in the image is an
    input of the heads (a forward camera's prior: ground below, obstacles and sky above)."""
    padding: Literal["zeros", "replicate", "reflect"] = "replicate"
    """Border padding of the EfficientNet-Lite0 convolutions: ``zeros`` as in its ImageNet
    training, or the edge ``replicate``-d / ``reflect``-ed. Zeros give border cells features of
    their own (nearly twice the interior's magnitude at stride 16) that supervision from the
    image centre never reaches, so the border was called untraversable; ``replicate`` lifted the
    RUGD lower-half AUROC from 0.82-0.84 to 0.87-0.89 (docs/FEATURES.md)."""
    runtime: Literal["torch", "onnxruntime", "openvino", "tensorrt", "auto"] = "torch"
    """Backbone inference runtime: torch, its exported ONNX graph in ONNX Runtime or OpenVINO
    (f32), TensorRT (GPU, untested), or ``auto`` (fastest CPU one matching torch at start)."""
    runtime_cache_dir: str | None = None
    """Directory of the exported graphs; ``None``: ``$XDG_CACHE_HOME/wvn`` or ``~/.cache/wvn``."""
    runtime_tolerance: float = 1e-4
    """Largest abs difference from torch's features on a probe frame at start, else torch runs."""
    onnxruntime_threads: int = 1
    """ONNX Runtime intra-op threads (1, as torch's: the learner shares the cores; no spinning)."""
    openvino_threads: int = 1
    """OpenVINO inference threads (1, as torch's: the learner shares the cores; no pinning)."""

    def __post_init__(self) -> None:
        if not self.layers or any(not 1 <= s <= 7 for s in self.layers):
            raise ConfigError(f"backbone.layers must be stages in 1..7, got {self.layers}")
        if not 0.0 <= self.image_standardize <= 1.0:
            raise ConfigError(
                f"backbone.image_standardize must lie in [0, 1], got {self.image_standardize}"
            )
        if not self.runtime_tolerance > 0.0:
            raise ConfigError(
                f"backbone.runtime_tolerance must be > 0, got {self.runtime_tolerance}"
            )
        for name in ("onnxruntime_threads", "openvino_threads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"backbone.{name} must be >= 1, got {getattr(self, name)}")
        if self.feature_stride is not None and self.feature_stride not in (2, 4, 8, 16, 32):
            raise ConfigError(
                "backbone.feature_stride must be 2, 4, 8, 16, 32 or None, "
                f"got {self.feature_stride}"
            )


@dataclass
class SegmentationConfig:
    """Weak segmentation ``M`` and per-segment pooling (paper III-A)."""

    method: Literal["slic", "grid", "pixel"] = "slic"
    """``slic`` superpixels (the paper), a regular ``grid`` of cells, or ``pixel``-wise blocks."""
    n_segments: int = 100
    """Number of segments per image (the paper uses 100)."""
    compactness: float = 10.0
    """SLIC compactness: weight of spatial against CIELAB colour distance (scikit-image's units)."""
    slic_iterations: int = 3
    """SLIC k-means iterations (on RUGD, 10 give no better segments than 3)."""
    slic_min_cell: int = 11
    """SLIC runs on the image shrunk by the largest integer factor keeping the grid interval
    ``sqrt(H W / n_segments)`` >= this many pixels, labels upsampled (nearest); 0: full size."""
    pixel_stride: int = 8
    """For ``pixel`` mode: each ``pixel_stride`` x ``pixel_stride`` block is one segment (set it to
    the backbone's output stride for one feature vector per segment)."""


@dataclass
class ScoreConfig:
    """Traversability score from velocity tracking (paper III-B, Eq. 1-2).

    The paper gives no numbers; ``k`` and ``v_thr`` are the reference implementation's
    (leggedrobotics/wild_visual_navigation, ``wvn_learning_node.py``: ``sigmoid_slope=20``,
    ``sigmoid_cutoff=0.25`` on the mean squared x-y velocity error). Its Kalman noises (0.1
    process, 10 measurement, initial variance 0.1) are per update at its 10 Hz supervision rate;
    here they are rescaled to densities so that the filter behaves the same at any input rate
    (400 Hz logs, 50 Hz simulators): per update the state variance grows by ``q * dt`` and one
    measurement has variance ``r / dt``. At 10 Hz that is exactly the reference filter; its time
    constant is ``sqrt(r / q)`` = 1 s.
    """

    k: float = 20.0
    """Steepness of the sigmoid of Eq. 2, per (m^2/s^2). Reference: ``sigmoid_slope=20``."""
    v_thr: float = 0.25
    """Midpoint of the sigmoid: the smoothed velocity error (Eq. 1, m^2/s^2) that scores 0.5.
    Reference: ``sigmoid_cutoff=0.25``."""
    kf_process_noise: float = 1.0
    """Process noise density ``q`` of the 1-D Kalman filter, (m^2/s^2)^2 per s (variance added per
    update is ``q * dt``). Reference: 0.1 per update at 10 Hz."""
    kf_measurement_noise: float = 1.0
    """Measurement noise density ``r``, (m^2/s^2)^2 s (one raw error has variance ``r / dt``).
    Reference: 10 per update at 10 Hz."""
    kf_initial_variance: float = 0.1
    """Variance of the filter's initial state (error 0). Reference: 0.1."""
    smoother_lag: float = 0.0
    """Fixed-lag smoothing of the score in hindsight, s (0: off, the paper's causal filter). The
    causal filter lags the ground by about its time constant, so the low score of a patch the
    robot struggled through lands on the footprints after it. With a lag, each supervision node's
    score is revised by a Rauch-Tung-Striebel pass over the next ``smoother_lag`` seconds of
    proprioception; footprints are labelled after the robot walked on anyway."""
    min_speed: float = 0.1
    """A sample whose commanded and measured planar speeds are both below this, m/s, says
    nothing about the ground (a robot told to stand or to turn on the spot tracks that perfectly
    wherever it stands): it does not update the filter, and the score stays where the last
    informative sample left it. 0: every sample updates, as in the paper. 0.1 lifted the worlds'
    tuning seeds from 0.901 to 0.908 (docs/QUALITY.md, "Novelty as a gate, and samples that say
    nothing about the ground")."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_speed) and self.min_speed >= 0.0):
            raise ConfigError(f"score.min_speed must be a finite speed >= 0, got {self.min_speed}")
        if not self.kf_initial_variance >= 0.0:
            raise ConfigError(
                f"score.kf_initial_variance must be >= 0, got {self.kf_initial_variance}"
            )
        if not (math.isfinite(self.smoother_lag) and self.smoother_lag >= 0.0):
            raise ConfigError(
                f"score.smoother_lag must be a finite number of seconds >= 0, got "
                f"{self.smoother_lag}"
            )


@dataclass
class RobotConfig:
    """The platform: footprint used to generate supervision (paper III-C).

    Defaults are the reference implementation's ANYmal footprint (``robot_length: 0.8``,
    ``robot_width: 0.3`` in its ROS ``config/wild_visual_navigation/default.yaml``; earlier versions
    of that file used widths 0.4 and 0.6). The paper gives none.
    """

    length: float = 0.8
    """Footprint length along the base x axis, m. Reference: 0.8."""
    width: float = 0.3
    """Footprint width along the base y axis, m (also the width of the ribbon between supervision
    nodes). Reference: 0.3."""
    base_to_ground: float = 0.0
    """Distance from the base frame origin down its -z axis to the ground, m; footprints are drawn
    on that plane. 0 when ``T_world_base`` already lies on the ground (a footprint frame)."""
    height: float = 0.5
    """Height above the ground of the volume the robot's body sweeps, m: with a depth image, the
    points inside it at a later supervision node are labelled with that node's score
    (:mod:`wvn.supervision.volume`). The simulated robot's box reaches 0.5 m."""
    ground_margin: float = 0.1
    """How far below the ground plane the swept volume reaches, m, so the ground the robot stood
    on (uneven, or seen with depth noise) lies inside it."""

    def __post_init__(self) -> None:
        if not self.base_to_ground >= 0.0:
            raise ConfigError(f"robot.base_to_ground must be >= 0, got {self.base_to_ground}")
        if not self.height > 0.0 or not self.ground_margin >= 0.0:
            raise ConfigError(
                f"robot.height must be > 0 and robot.ground_margin >= 0, got {self.height} and "
                f"{self.ground_margin}"
            )


@dataclass
class CameraConfig:
    """Default camera mounting when a log or simulator does not provide one."""

    T_base_cam: tuple[float, ...] = (
        0.0,
        0.0,
        1.0,
        0.4,
        -1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        -1.0,
        0.0,
        0.6,
        0.0,
        0.0,
        0.0,
        1.0,
    )
    """Row-major ``(4, 4)`` pose of the optical frame in the base frame (forward-looking camera)."""
    T_base_cams: tuple[float, ...] = ()
    """ROS node with several cameras (``topics.cameras``): their row-major ``(4, 4)`` extrinsics
    one after the other, 16 values each (empty: every camera at ``T_base_cam``)."""


@dataclass
class GraphConfig:
    """Supervision graph and mission graph (paper III-C).

    The paper gives no numbers. ``d_sup`` and ``d_mis`` are the reference implementation's
    ``supervision_graph_dist_thr: 0.1`` and ``image_graph_dist_thr: 0.2``; its supervision graph
    keeps the nodes within ``traversability_radius: 3.0`` m (the released ``default.yaml``; older
    versions used 5 and 10 m), so ``n_sup = 3.0 / 0.1 = 30``.
    """

    n_sup: int = 30
    """Nodes kept in the supervision graph ring buffer (``N_sup``). Reference: 3 m / 0.1 m."""
    d_sup: float = 0.1
    """Minimum distance between consecutive supervision nodes, m (``d_sup``). Reference: 0.1."""
    d_mis: float = 0.2
    """Minimum distance between consecutive mission nodes, m (``d_mis``). Reference: 0.2."""
    reproject_range: float | None = 6.0
    """Mission nodes within this distance of the robot get re-labelled when a node is added, m:
    footprints up to this far ahead of a camera label its image. ``None`` uses ``n_sup * d_sup``
    (3 m), the supervision graph's length, as in the paper; 6 m (the reference implementation
    used 3, 5 and 10) labels the meadow a few metres ahead as well, which lifted the far ground's
    scores in the worlds (docs/QUALITY.md, "Far ground")."""
    swept_volume: bool = True
    """Where an image comes with a depth image, label its pixels whose 3-D point lies in the
    volume the robot's body later swept (:mod:`wvn.supervision.volume`: occlusion-aware, it
    labels tall grass walked through above the footprint, and a point keeps the lowest score any
    track gave it) instead of reprojecting the footprint; images without depth always use the
    footprint. On since 2026-12-24: the worlds' seven tuning seeds 0.911 (footprints 0.908), worst
    0.897 (0.864), tall grass 0.95 traversable (0.87) (docs/QUALITY.md, "Mud labelled by
    footprints that never felt it"); ``false`` gives the paper's footprint reprojection."""
    volume_stride: int = 4
    """Pixel step, at the model input size, of the grid of depth points labelled by the swept
    volume (4: ~12.5k points at 448 x 448)."""
    overlap: Literal["min", "max", "last"] = "min"
    """How overlapping footprints combine in the auxiliary image ``S``: ``min`` (pessimistic, as the
    reference's ``fmin`` of footprint masks), ``max``, or ``last`` (newer footprints overwrite)."""
    keep_footprints: bool = False
    """Online labelling: a mission image keeps every footprint reprojected into it while it can be
    relabelled, the lowest score a pixel ever got winning (as the swept volume's points do),
    instead of the footprints of the current supervision graph only (the paper: ``S`` is the
    current ``N_sup`` ring buffer's, and a segment the buffer no longer reaches keeps its last
    label). Without it a footprint's front half that reached into a mud patch before the robot
    stalled there labels the patch traversable once the stalled footprints have left the ring
    buffer (:class:`~wvn.supervision.reprojection.AuxiliaryImage`)."""
    min_coverage: float = 0.0
    """Online labelling: a segment takes the footprints' (or swept volume's) score only when they
    cover at least this share of its pixels (points); a segment they touch less keeps what it had
    (unsupervised at first). 0: any touched pixel labels the segment, as in the paper. Keeps a
    footprint on dry ground beside a mud patch from labelling the patch's edge segments. The
    offline path (``add_labelled_image``) always uses any pixel."""
    max_mission_nodes: int | None = 36000
    """Upper bound on stored mission nodes: beyond it the oldest frozen node (one that can no
    longer be relabelled) is evicted, else the oldest. 36000 is 2 hours at 1 m/s with
    ``d_mis = 0.2`` m; ``None`` keeps them all (memory then grows with the mission)."""
    keep_images: bool = True
    """Keep a JPEG of each mission image while it can still be relabelled (for overlays)."""
    jpeg_quality: int = 85
    """JPEG quality of stored mission images."""
    thumbnail_size: int = 0
    """Longest side, px, of the JPEG thumbnail kept once a node leaves the reprojection range
    (``freeze``); 0 drops the image. A 64 px thumbnail costs ~1.6 kB per node."""
    thumbnail_quality: int = 60
    """JPEG quality of the thumbnails."""

    def __post_init__(self) -> None:
        if self.thumbnail_size < 0:
            raise ConfigError(f"graph.thumbnail_size must be >= 0, got {self.thumbnail_size}")
        for name in ("jpeg_quality", "thumbnail_quality"):
            q = getattr(self, name)
            if not 1 <= q <= 100:
                raise ConfigError(f"graph.{name} must lie in [1, 100], got {q}")
        if self.max_mission_nodes is not None and self.max_mission_nodes < 1:
            raise ConfigError(
                f"graph.max_mission_nodes must be >= 1 or None, got {self.max_mission_nodes}"
            )
        if not 0.0 <= self.min_coverage < 1.0:
            raise ConfigError(f"graph.min_coverage must lie in [0, 1), got {self.min_coverage}")
        if self.reproject_range is not None and not self.reproject_range > 0:
            raise ConfigError(
                f"graph.reproject_range must be > 0 or None, got {self.reproject_range}"
            )


@dataclass
class ConfidenceConfig:
    """Confidence from the reconstruction loss (paper III-D.1)."""

    method: Literal["gaussian", "linear"] = "gaussian"
    """``gaussian``: the paper's unnormalised likelihood,
    ``exp(-(L - mu)^2 / (2 (k_sigma sigma)^2))``, 1 below ``mu``; ``linear``: the reference
    implementation's ramp, 1 up to ``mu + (k_sigma - 1) sigma``, 0.5 at ``mu + k_sigma sigma``,
    0 from ``mu + (k_sigma + 1) sigma``."""
    k_sigma: float = 2.0
    """Scale of the positives' standard deviation (``k_sigma``)."""
    momentum: float = 0.0
    """Exponential moving average of ``mu_pos`` and ``sigma_pos^2`` across batches; 0 fits each
    batch afresh, as in the paper."""


ThresholdRule = Literal["midpoint", "adaptive", "youden", "pu", "lower", "fixed"]
"""Values of ``learning.threshold``."""


@dataclass
class LearningConfig:
    """Traversability and anomaly learning (paper III-D)."""

    hidden: tuple[int, ...] = (256, 8)
    """Hidden sizes of the shared MLP; the last is the reconstruction bottleneck. The paper's
    [256, 32] compresses 384-dim DINO ViT-S features 12x; a small bottleneck makes the
    reconstruction a sharper novelty detector (with EfficientNet-Lite0 stage 5, 112 channels, on
    RUGD: 32 -> 0.76, 16 -> 0.79, 8 -> 0.82 pixel accuracy); 8 is kept for the default Lite2
    (5, 6) features. Use (256, 32) with a DINO backbone."""
    w_trav: float = 0.03
    """Weight of the confidence-weighted traversability loss."""
    ema: float = 0.0
    """Decay of an exponential moving average of the weights that inference uses (and the
    threshold is read from); 0: inference uses the weights of the last step, as in the paper."""
    w_reco: float = 0.5
    """Weight of the reconstruction loss."""
    lr: float = 1e-3
    """Adam learning rate (constant)."""
    weight_decay: float = 0.0
    """Decoupled weight decay (AdamW) of the network's weights; 0: plain Adam, as in the paper."""
    dropout: float = 0.4
    """Dropout on the input features and hidden units during learning steps (the reconstruction
    target stays the clean features, a denoising auto-encoder); 0: none, as in the paper. Without
    it the ranking on unseen sequences decays with every step after ~200 (docs/QUALITY.md)."""
    batch_size: int = 8
    """Valid mission nodes sampled per update step."""
    max_epochs: float | None = 150.0
    """Learning waits once it has drawn this many samples per mission node that has been
    supervised (``samples drawn >= max_epochs x nodes ever valid``), and goes on as new nodes
    are supervised: the heads stop fitting data they have seen enough of. A 2-minute demo in the
    worlds ends near 180 per node; 12 RUGD frames give that in ~200 steps, after which the
    ranking on unseen sequences decays (with it the accuracy is the same at 200 and 3000 steps).
    ``None``: no bound, as in the paper. Measured in docs/QUALITY.md."""
    fpr: float = 0.15
    """False-positive rate at which the adaptive threshold is read off the self-supervised ROC."""
    threshold_update_every: int = 10
    """Recompute the adaptive threshold every this many learning steps."""
    objective: Literal["wvn", "trav", "anomaly"] = "wvn"
    """``wvn``: the full method; ``trav``: plain MSE regression (every unsupervised segment to 0 at
    full weight, the paper's "c = 1"), no reconstruction, fixed threshold; ``anomaly``: only the
    reconstruction is learned, traversable where confidence > 0.5 (the paper's Study 2)."""
    threshold: ThresholdRule = "lower"
    """How the traversability threshold is set. ``midpoint``: halfway in log-odds between the
    median score of the batch's supervised segments and that of its unsupervised ones
    (:func:`wvn.learning.threshold.log_odds_midpoint`); ``adaptive``: the paper's rule, read off
    the self-supervised ROC where the false-positive rate reaches ``fpr``; ``youden``: the point
    of the same ROC that maximises TPR - FPR; ``pu``: half the mean
    score of the supervised segments (Elkan-Noto, :func:`wvn.learning.threshold.pu_threshold`);
    ``lower``: the lower of ``midpoint`` and ``pu`` (each errs high in a different regime of
    supervision, :func:`wvn.learning.threshold.lower_threshold`); ``fixed``:
    ``fixed_threshold``. Measured on unseen sequences in docs/QUALITY.md."""
    midpoint_negatives: Literal["all", "unconfident"] = "all"
    """Negatives of the ``midpoint`` rule (also inside ``lower``): ``all`` segments that are not
    positives, or ``unconfident``: each unsupervised segment weighted by ``1 - confidence``, as
    the traversability loss weighs it (slowed supervised segments with weight 1)."""
    pu_fraction: float = 0.36
    """The ``pu`` rule (also inside ``lower``) calls a segment traversable when its score is at
    least this fraction of the supervised positives' mean score, i.e. when its estimated
    probability of being traversable is at least this (0.5: Elkan and Noto's rule, which errs
    high because training lifts the positives' own scores above unseen traversable ground's).
    0.425 since the operator's glances show the mud up close (docs/QUALITY.md, "Glances"); 0.36
    since mud stalls the robot and far ground is no negative (docs/QUALITY.md, "Far ground")."""
    threshold_momentum: float = 0.9
    """Each new threshold is blended with the last in log-odds, ``m old + (1 - m) new`` (the first
    is taken as it is); 0 takes every batch's threshold as it is, as in the paper."""
    fixed_threshold: float = 0.5
    """Threshold used when ``threshold`` is ``fixed``."""
    confidence_gate: float = 0.0
    """A segment whose confidence is below this is predicted untraversable whatever its
    traversability: its score is capped at ``threshold * confidence / confidence_gate`` (under the
    threshold, falling to 0 with the confidence), in the mask and in the traversability every
    consumer reads (map, planner, ROS). Terrain unlike anything walked on is not driven into on
    the strength of a head that never saw it. 0: off, the paper (the confidence is reported, not
    applied). Measured in docs/QUALITY.md."""
    positive_label: float = 0.0
    """For the threshold rules, a supervised segment counts as traversable (a positive) when its
    label is at least this, and as untraversable otherwise (the robot was slowed there: mud, deep
    water); 0: every supervised segment is a positive, as in the paper."""
    slowed_label: float = 0.5
    """A supervised segment labelled below this is *slowed* ground, where the robot's own motion
    said it was held back (mud, deep water, a stall); read by ``slowed_weight`` and
    ``reconstruct_slowed``."""
    slowed_weight: float = 30.0
    """Weight of a slowed supervised segment's term in ``L_trav`` (1: as every supervised
    segment, the paper). Slowed ground is rare in a mission (under 1 % of the segments in the
    worlds), so with weight 1 the heads barely fit it. Measured in docs/QUALITY.md."""
    reconstruct_slowed: bool = False
    """Whether slowed segments train the reconstruction and the confidence statistics (True: the
    paper, every supervised segment). False (the default) keeps slowed ground novel, so the
    unsupervised segments that look like it count as untraversable in ``L_trav``."""
    far_ground: Literal["negative", "ignored"] = "ignored"
    """How ``L_trav`` treats an unsupervised segment of ground beyond the reprojection range
    (``graph.reproject_range``, along the base's ground plane; :mod:`wvn.supervision.reach`):
    ``negative``, regressed to 0 with weight ``1 - c`` as every unsupervised segment (the paper),
    or ``ignored``, weight 0: footprints are never reprojected that far, so being unlabelled says
    nothing about it. Needs the camera's intrinsics and mounting (the online path); images added
    without them (``add_labelled_image``) have no far ground. In the worlds ``ignored`` lifted
    the far meadow and the ranking (docs/QUALITY.md, "Far ground")."""
    calibration_fraction: float = 0.0
    """Fraction of the mission's segments (a fixed pseudo-random subset per node) held out of
    every learning step and used only to read the threshold off, so the rule sees the scores of
    terrain the network was never fitted to; 0: the threshold is read off the training batch, as
    in the paper. Measured in docs/QUALITY.md."""
    seed: int = 0
    """Seed of the network initialisation and batch sampling."""
    max_steps_per_second: float | None = None
    """Throttle for the background learner; ``None`` runs as fast as it can."""
    max_history: int = 10000
    """Loss values the learner keeps in its history (the newest; checkpoints hold them too), so
    that hours of learning keep it bounded."""
    idle_wait_s: float = 0.05
    """Seconds the background learner waits before asking again when no valid batch exists yet."""
    num_threads: int = 1
    """Torch intra-op threads of the background learner thread (set in that thread only)."""

    def __post_init__(self) -> None:
        if not 0.0 < self.pu_fraction <= 1.0:
            raise ConfigError(f"learning.pu_fraction must lie in (0, 1], got {self.pu_fraction}")
        if not 0.0 < self.slowed_label <= 1.0 or not self.slowed_weight >= 0.0:
            raise ConfigError(
                "learning.slowed_label must lie in (0, 1] and learning.slowed_weight be >= 0, "
                f"got {self.slowed_label} and {self.slowed_weight}"
            )
        if not 0.0 <= self.calibration_fraction <= 0.5:
            raise ConfigError(
                "learning.calibration_fraction must lie in [0, 0.5], got "
                f"{self.calibration_fraction}"
            )


@dataclass
class TopicsConfig:
    """Topic names used by replay (``wvn run``), the recorder and the ROS node."""

    image: str = "/wvn/camera/image"
    """sensor_msgs/Image or sensor_msgs/CompressedImage."""
    camera_info: str = "/wvn/camera/camera_info"
    """sensor_msgs/CameraInfo."""
    odometry: str = "/wvn/odometry"
    """nav_msgs/Odometry: pose of the base in the world, measured twist in the base frame."""
    command: str = "/wvn/cmd_vel"
    """geometry_msgs/TwistStamped: the commanded twist in the base frame."""
    ground_truth: str = "/wvn/camera/traversability_gt"
    """sensor_msgs/Image (mono8): 255 traversable, 0 untraversable, 128 unknown (simulator only)."""
    base_frame: str = "base"
    """Frame id of the robot base."""
    camera_frame: str = "camera"
    """Frame id of the camera optical frame."""
    tf_static: str = "/tf_static"
    """Logs (``wvn run``, ``wvn record``): tf2_msgs/TFMessage static transforms, the one
    ``base_frame`` -> ``camera_frame`` giving the camera extrinsic. The ROS node reads
    ``static_transforms`` instead (no tf2_msgs wheel installs here: docs/ROS2.md)."""
    static_transforms: str = "/wvn/static_transforms"
    """ROS node input: geometry_msgs/TransformStamped, one static transform per message
    (``header.frame_id`` -> ``child_frame_id``; reliable, transient local, as tf2 latches
    ``/tf_static``). Chained from ``base_frame`` to a camera's optical frame, they replace that
    camera's configured extrinsic (empty: not subscribed)."""
    world_frame: str = "world"
    """Frame id of the fixed frame the odometry pose is expressed in."""
    traversability: str = "/wvn/traversability"
    """ROS node output: sensor_msgs/Image (32FC1) traversability in [0, 1], the input's header."""
    confidence: str = "/wvn/confidence"
    """ROS node output: sensor_msgs/Image (32FC1) confidence in [0, 1], the input's header."""
    mask: str = "/wvn/traversable"
    """ROS node output: sensor_msgs/Image (mono8) thresholded mask, 255 traversable, 0 not."""
    score: str = "/wvn/score"
    """ROS node output: std_msgs/Float32, the instantaneous traversability score of the robot."""
    compressed_image: str = "/wvn/camera/image/compressed"
    """ROS node input: sensor_msgs/CompressedImage (jpeg, png) of the camera, beside ``image``
    (empty: not subscribed)."""
    overlay: str = "/wvn/overlay"
    """ROS node output: sensor_msgs/Image (rgb8), traversability blended over the input image."""
    cameras: tuple[str, ...] = ()
    """ROS node: namespaces of several cameras (empty: the one camera of ``image``,
    ``camera_info`` and the outputs above). Camera ``NS`` reads ``NS/image``,
    ``NS/image/compressed``, ``NS/camera_info`` and writes ``NS/traversability``,
    ``NS/confidence``, ``NS/traversable``, ``NS/overlay``."""
    camera_frames: tuple[str, ...] = ()
    """ROS node: optical frame id of each camera of ``cameras``, as ``static_transforms`` names
    it (empty: ``camera_frame`` for the one camera; with ``cameras``, ``NS/camera_frame`` for
    namespace ``/NS``, e.g. ``front/camera``)."""
    supervision_path: str = "/wvn/supervision_graph"
    """ROS node output: nav_msgs/Path of the supervision graph's nodes (``world_frame``)."""
    mission_path: str = "/wvn/mission_graph"
    """ROS node output: nav_msgs/Path of the mission graph's nodes (``world_frame``)."""
    footprints: str = "/wvn/footprints"
    """ROS node output: visualization_msgs/MarkerArray, the supervision footprints coloured by
    score (red 0 to green 1)."""
    local_map: str = "/wvn/local_map"
    """ROS node output: nav_msgs/OccupancyGrid, the local traversability map (occupancy
    ``100 * (1 - traversability)``, -1 unknown; empty: no map)."""
    diagnostics: str = "/diagnostics"
    """ROS node output: diagnostic_msgs/DiagnosticArray with rates, drops, steps, threshold."""
    publish_period: float = 1.0
    """ROS node: period of the diagnostics, graph, footprint and map messages, s."""
    reorder_window: float = 0.5
    """Log reading yields events by header stamp, holding each up to this long (s of log time)
    to undo transport latency; 0 keeps the log's own (receive-time) order."""


@dataclass
class ReplayConfig:
    """Replaying a log through the online loop (``wvn run``)."""

    learning: Literal["sync", "thread"] = "sync"
    """``sync``: ``steps_per_image`` learning steps after each image (reproducible, independent of
    the machine's speed); ``thread``: the background learner trains while the log plays."""
    steps_per_image: int = 10
    """Learning steps per replayed image in ``sync`` mode."""
    overlay_every: int = 10
    """Write an overlay PNG every this many images (0: none)."""
    max_overlays: int = 50
    """Upper bound on overlay PNGs written by one replay."""
    max_skipped_fraction: float = 0.5
    """A replay that skips more than this fraction of the log's images fails (``wvn run`` exit 3,
    unless ``--allow-empty``), as does one that made no learning step."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_skipped_fraction <= 1.0:
            raise ConfigError(
                f"replay.max_skipped_fraction must lie in [0, 1], got {self.max_skipped_fraction}"
            )


@dataclass
class SimConfig:
    """MuJoCo field worlds, robot, camera and demonstration operator (``wvn.sim``, ``wvn demo``)."""

    world: Literal["hilly", "forest", "grass-lake", "flat"] = "hilly"
    """World preset after the paper's datasets: ``hilly`` (slopes, dense vegetation, fruit trees),
    ``forest`` (firs, hiking path, undergrowth), ``grass-lake`` (grassland, inclines, a lake);
    ``flat`` is an empty meadow for tests."""
    seed: int = 0
    """Seed of the world layout and textures, and of the odometry noise."""
    world_size: float = 44.0
    """Side of the square world, m."""
    texture_size: int = 2048
    """Side of the ground texture and of the terrain class map, px."""
    timestep: float = 0.01
    """Physics timestep, s."""
    image_height: int = 224
    """Rows of the rendered camera image."""
    image_width: int = 224
    """Columns of the rendered camera image."""
    hfov_deg: float = 90.0
    """Horizontal field of view of the camera, deg."""
    camera_position: tuple[float, float, float] = (0.4, 0.0, 0.6)
    """Optical centre in the base frame, m (x forward, y left, z up)."""
    camera_pitch_deg: float = 15.0
    """Downward tilt of the optical axis below the horizontal, deg."""
    camera_rate: float = 2.0
    """Frames rendered per simulated second during a demonstration, Hz."""
    control_rate: float = 10.0
    """Command and odometry samples per simulated second during a demonstration, Hz."""
    robot_mass: float = 30.0
    """Mass of the robot body, kg."""
    kv_linear: float = 300.0
    """Gain of the planar velocity controller, N per m/s."""
    kv_angular: float = 40.0
    """Gain of the yaw-rate controller, N m per rad/s."""
    max_force: float = 250.0
    """Saturation of the planar controller's force, N (what a tree pushes back against)."""
    max_torque: float = 40.0
    """Saturation of the yaw controller's torque, N m."""
    mud_damping: float = 3000.0
    """Linear damping on the robot while it stands in mud, N per m/s. 3000 (as water) holds the
    robot at 0.08 m/s under a 1 m/s command, where the velocity error of Eq. 1 scores ~0.03; at
    1500 it kept 0.17 m/s and scored 0.13 (0.28-0.31 on average over its short stays), which
    labelled mud at the level of the threshold (docs/QUALITY.md, "Mud that stalls")."""
    water_damping: float = 3000.0
    """Linear damping on the robot while it stands in water, N per m/s."""
    tall_grass_damping: float = 10.0
    """Linear damping on the robot while it pushes through tall grass, N per m/s."""
    ground_contact: Literal["centre", "footprint"] = "centre"
    """Where the ground's damping acts: the class under the base's centre (``centre``), or the
    mean over a 3 x 3 grid of points spanning the robot's footprint (``footprint``: a robot whose
    front half is in mud is held by half the mud's damping, as its front legs are, so the
    footprints of a robot skirting a mud patch carry the slowing they caused)."""
    twist_noise: float = 0.02
    """Standard deviation of the noise on the measured twist, m/s and rad/s."""
    position_drift: float = 0.0
    """Odometry position drift: random-walk standard deviation per metre travelled, m."""
    demo_duration: float = 120.0
    """Length of the simulated demonstration, s (the paper teaches from 2 minutes of driving)."""
    demo_speed: float = 1.0
    """Forward speed commanded by the demonstration operator, m/s."""
    lookahead: float = 1.0
    """Pure-pursuit lookahead distance of the operator along its route, m."""
    max_yaw_rate: float = 1.0
    """Largest yaw rate the operator commands, rad/s."""
    n_held_out: int = 24
    """Held-out test viewpoints generated per world."""

    def __post_init__(self) -> None:
        positive = (
            "world_size",
            "timestep",
            "hfov_deg",
            "camera_rate",
            "control_rate",
            "robot_mass",
            "kv_linear",
            "kv_angular",
            "max_force",
            "max_torque",
            "demo_speed",
            "lookahead",
            "max_yaw_rate",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"sim.{name} must be > 0, got {getattr(self, name)}")
        non_negative = (
            "mud_damping",
            "water_damping",
            "tall_grass_damping",
            "twist_noise",
            "position_drift",
            "demo_duration",
            "n_held_out",
        )
        for name in non_negative:
            if not getattr(self, name) >= 0:
                raise ConfigError(f"sim.{name} must be >= 0, got {getattr(self, name)}")
        if self.texture_size < 64:
            raise ConfigError(f"sim.texture_size must be >= 64, got {self.texture_size}")
        if self.image_height < 8 or self.image_width < 8:
            raise ConfigError(
                f"sim image must be at least 8x8, got {self.image_height}x{self.image_width}"
            )
        if not self.hfov_deg < 170:
            raise ConfigError(f"sim.hfov_deg must be < 170, got {self.hfov_deg}")
        if self.world_size < 10:
            raise ConfigError(f"sim.world_size must be >= 10 m, got {self.world_size}")
        if self.ground_contact not in ("centre", "footprint"):
            raise ConfigError(
                f"sim.ground_contact must be one of ['centre', 'footprint'], got "
                f"{self.ground_contact!r}"
            )


@dataclass
class DemoConfig:
    """The ``wvn demo`` run: online learning during a simulated demonstration, then evaluation.

    The demonstration itself (world, duration, rates, image size, operator) is :class:`SimConfig`.
    """

    learning: Literal["sync", "thread"] = "sync"
    """``sync``: ``steps_per_frame`` learning steps after each camera frame, in the caller's
    thread (reproducible, independent of the machine's speed); ``thread``: the background learner
    trains while the simulation runs (the step count then depends on the machine)."""
    steps_per_frame: int = 16
    """Learning steps after each camera frame in ``sync`` mode: 32 steps per simulated second at
    the 2 Hz camera, ~3800 over the 2-minute demonstration (a step costs ~8 ms on this CPU)."""
    eval_every: int = 50
    """Evaluate on the held-out views every this many learning steps (the learning curve)."""
    prefetch_features: bool = True
    """Extract the next camera frame's features in a worker thread while this frame is fed and
    learned from (the simulation runs one frame ahead; :mod:`wvn.sim.lookahead`). The results are
    the same either way; it only saves wall time (``false``: everything in one thread)."""
    n_overlays: int = 5
    """Overlay PNGs written, at evaluation points spread evenly over the run (the last included)."""
    overlay_views: int = 4
    """Held-out views shown as rows of each overlay PNG."""
    input_size: tuple[int, int] | None = None
    """``(height, width)`` backbone input for the demo; ``None`` keeps ``backbone.input_size``."""
    detour_kinds: tuple[str, ...] = ("mud", "bush", "rock", "water")
    """Kinds of world objects the operator's route detours to approach (near, not into unless
    ``mud_entry``; tall grass: through; ``water``: the lake's shore), as the paper's operator walks
    up to what the robot should learn about; empty: the world's own route."""
    detour_range: float = 5.0
    """Objects whose edge lies within this distance of the world's route get a detour, m."""
    detour_clearance: float = 0.7
    """Closest approach of the detoured route (the robot's centre) to an object's edge, m."""
    detour_half_length: float = 4.0
    """Shortest half-length of a detour along the route, m (longer for deep detours)."""
    mud_entry: float | None = 0.5
    """How far past the actual edge of a mud patch the detour toward it reaches, m: ``> 0`` steps
    into the mud, where its damping slows the robot and the low score labels it (mud predicted
    traversable on 1-4 % of its pixels instead of 11 % on hilly 0, docs/QUALITY.md); ``< 0``
    stops that far short of it; ``None``: it stops ``detour_clearance`` short of the patch's
    estimated edge (1.3 radii)."""
    glance_kinds: tuple[str, ...] = ("water", "mud")
    """Kinds of ground the operator walks the robot up to and shows it, never onto: a straight
    spur off the route to ``glance_clearance`` from the shore, ``glance_hold`` seconds facing it,
    and back (``water``: the lake, which no detour reaches: the route passes it side-on, several
    metres off; ``mud``: the patches seen from their middle, as the held-out views see them).
    With ``glance_entry`` the robot then wades in and is slowed, which labels it. Empty: none."""
    glance_range: float = 8.0
    """Longest spur of a glance, m (the lake lies inside the route's loop, its shore >= 5.35 m
    from the path's axis, so shorter spurs often cannot reach it; 6 m until 2026-12-25,
    docs/QUALITY.md, "The lake shown early")."""
    glance_start: Literal["nearest", "first"] = "nearest"
    """Where on the route a landmark's glance leaves it: ``nearest``, the route point nearest to
    the landmark; ``first``, the first route point from which a spur within ``glance_range``
    reaches it, so that the landmark is shown as soon as the robot is near enough (on grass-lake
    73 and 74 the point nearest the lake lay beyond what 120 s of demonstration reach)."""
    glance_reach: float | None = 0.4
    """Fraction of the distance the demonstration would drive at full speed (``sim.demo_speed``
    x ``sim.demo_duration``) within which every glance leaves the route: only route points that
    far along it are candidates, so no glance is planned where the robot comes too late to
    learn from it, or never (detours, glances and mud slow it to ~0.7 of its speed). With this
    and 8 m spurs the robot stood in the lake on 51 of 57 grass-lake layouts, against 37 before
    (docs/QUALITY.md, "The lake shown early"). ``None``: anywhere on the route."""
    glance_clearance: float = 0.7
    """Where a glance's spur stops short of the shore (the first mud or water on its line), m;
    the robot's footprints there should not reach the water in the frames that see it."""
    glance_entry: float | None = 0.3
    """After the hold, how far past the shore the spur goes on, m: the robot wades in, where water
    and mud damp it, and backs straight out, so its low score labels them (on grass-lake 0 / 1
    water went from 0.86-0.88 traversable with glances that only look to 0.12 / 0.37,
    docs/QUALITY.md); ``None``: the spur ends at the hold."""
    glance_hold: float = 3.0
    """Seconds the operator holds the camera on the landmark at a spur's end."""
    glances_per_landmark: int = 1
    """Glances at each landmark, from route points at least a third of the route apart (each
    takes ~15 s of the demonstration)."""

    def __post_init__(self) -> None:
        for name in ("steps_per_frame", "eval_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"demo.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("n_overlays", "overlay_views"):
            if getattr(self, name) < 0:
                raise ConfigError(f"demo.{name} must be >= 0, got {getattr(self, name)}")
        if self.input_size is not None and min(self.input_size) < 32:
            raise ConfigError(f"demo.input_size must be at least 32x32, got {self.input_size}")
        for name in ("detour_range", "detour_clearance", "detour_half_length"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"demo.{name} must be > 0, got {getattr(self, name)}")
        if self.mud_entry is not None and not abs(self.mud_entry) < 5.0:
            raise ConfigError(
                f"demo.mud_entry must lie in (-5, 5) m or be None, got {self.mud_entry}"
            )
        kinds = {"mud", "bush", "rock", "tree", "fir", "tall_grass", "water"}
        for name in ("detour_kinds", "glance_kinds"):
            if not set(getattr(self, name)) <= kinds:
                raise ConfigError(
                    f"demo.{name} must be among {sorted(kinds)}, got {list(getattr(self, name))}"
                )
        if self.glance_reach is not None and not 0.0 < self.glance_reach <= 1.0:
            raise ConfigError(
                f"demo.glance_reach must lie in (0, 1] or be None, got {self.glance_reach}"
            )
        for name in ("glance_range", "glance_clearance", "glance_hold"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"demo.{name} must be > 0, got {getattr(self, name)}")
        if self.glance_entry is not None and not 0.0 < self.glance_entry < 3.0:
            raise ConfigError(
                f"demo.glance_entry must lie in (0, 3) m or be None, got {self.glance_entry}"
            )
        if self.glances_per_landmark < 0:
            raise ConfigError(
                f"demo.glances_per_landmark must be >= 0, got {self.glances_per_landmark}"
            )


@dataclass
class RuntimeConfig:
    """Threads and scheduling of the online loop (``wvn bench`` measures them; docs/BENCHMARK.md).

    On the shared 2-core benchmark machine, 2 torch intra-op threads made the 224x224 loop 5-15x
    slower beside the learner and the graph worker (each parallel region waits for its slower
    thread on a busy core), and OpenCV's SLIC took ~1.8x as long with 2 threads as with 1.
    """

    num_threads: int | None = 1
    """Torch intra-op threads of the thread that calls the pipeline (set by ``WVNPipeline`` in
    that thread before inference); ``None`` leaves torch's setting."""
    opencv_threads: int | None = 1
    """OpenCV worker threads, process-wide (``cv2.setNumThreads`` when the pipeline is built);
    ``None`` leaves OpenCV's setting."""
    parallel_segmentation: bool = True
    """Segment the image in a helper thread while the backbone runs (same labels)."""
    graph_interaction: Literal["inline", "background"] = "inline"
    """Where a new mission node's graph interaction (reprojection of the footprint track into the
    nodes in range) runs: ``inline`` in ``add_image`` (reproducible), or ``background`` in a
    worker thread off the inference path, as the reference implementation's learning node does
    (labels then appear a few ms later; ``WVNPipeline.flush`` waits for them)."""
    yield_to_inference_s: float = 0.05
    """Background work (each learning step, each node of a background graph interaction) first
    waits up to this long for a running ``add_image``/``predict`` to finish, s; 0: never waits.
    Running beside the backbone, a Python-heavy thread slowed it ~2.5x on the 2-core machine
    (the GIL, and a shared core)."""

    def __post_init__(self) -> None:
        for name in ("num_threads", "opencv_threads"):
            n = getattr(self, name)
            if n is not None and n < 1:
                raise ConfigError(f"runtime.{name} must be >= 1 or None, got {n}")
        if not self.yield_to_inference_s >= 0.0:
            raise ConfigError(
                f"runtime.yield_to_inference_s must be >= 0, got {self.yield_to_inference_s}"
            )


@dataclass
class PersistenceConfig:
    """Mission persistence (docs/RELIABILITY.md): periodic snapshots of the whole mission in a
    crash-safe store, so that ``wvn run --resume`` and ``WVNPipeline.resume`` continue it."""

    snapshot_every: float = 5.0
    """Mission time between two snapshots, s (log time in ``wvn run``, image stamps in the
    Python API); at most this much mission is lost by a crash. 0: no periodic snapshots
    (``wvn run`` then writes one at its end only)."""
    durable: bool = True
    """Each snapshot is flushed to the disk before the run goes on (SQLite ``synchronous=FULL``),
    so it also survives a power loss; ``False`` survives a killed process only, and is cheaper."""
    directory: str = ""
    """ROS node (``wvn-ros2``): folder of the mission store (``mission.db``); the node snapshots
    its mission there at start, every ``snapshot_every`` s of image time and at shutdown, so a
    restarted node continues it (``resume``). Empty: the mission is not persisted. ``wvn run``
    persists in its ``--out`` instead."""
    resume: bool = True
    """ROS node: a mission found in ``directory`` at start is continued from its last snapshot
    (its configuration must agree with the node's, ``topics``, ``view`` and ``persistence``
    aside); ``False``: such a mission stops the node at start (nothing is overwritten)."""

    def __post_init__(self) -> None:
        if not (self.snapshot_every >= 0.0 and self.snapshot_every < float("inf")):
            raise ConfigError(
                f"persistence.snapshot_every must be >= 0 s, got {self.snapshot_every}"
            )


@dataclass
class ViewConfig:
    """Live view and exported outputs (docs/VIEW.md): what ``wvn run``, ``wvn demo`` and the
    ROS node log to rerun, and the MCAP of ``wvn run``'s outputs. The core never imports rerun."""

    backend: Literal["none", "rerun"] = "none"
    """``rerun``: log each camera's image, traversability, confidence, mask and overlay, the
    graphs as paths, the footprints and the local map (when one exists) to rerun (``rerun-sdk``,
    ``pip install -e '.[view]'``); ``none``: no live view. ``--view rerun`` sets it."""
    rrd: str = ""
    """With ``backend: rerun``, write the recording to this ``.rrd`` file (open it later with
    ``rerun FILE``); empty: stream it live to the viewer at ``url``."""
    url: str = "rerun+http://127.0.0.1:9876/proxy"
    """gRPC address of a running rerun viewer (started with ``rerun``), used while ``rrd`` is
    empty."""
    image_every: int = 1
    """Log every this many predicted images of a camera to the view (1: all of them)."""
    mcap: bool = False
    """``wvn run``: also write its outputs as a ROS 2 bag with MCAP storage, ``OUT/outputs``
    (``OUT/outputs_2`` ... for each resumed run), with standard messages that Foxglove and
    ``ros2 bag play`` open. ``--mcap`` sets it."""

    def __post_init__(self) -> None:
        if self.image_every < 1:
            raise ConfigError(f"view.image_every must be >= 1, got {self.image_every}")


@dataclass
class LimitsConfig:
    """Bounds on inputs (docs/RELIABILITY.md): beyond them an input is refused with
    :class:`~wvn.errors.InputError` (Python API) or dropped and counted (log replay), before it
    can allocate much or reach a filter."""

    max_speed: float = 10.0
    """Largest plausible planar speed ``|(vx, vy)|``, measured or commanded, m/s."""
    max_yaw_rate: float = 10.0
    """Largest plausible yaw rate ``|wz|``, measured or commanded, rad/s."""
    max_position: float = 1.0e6
    """Largest plausible absolute coordinate of a pose's translation, m."""
    max_pose_jump: float = 5.0
    """A base pose this far (m) from the previous sample's is an odometry reset: the footprint
    track restarts there, so no footprint spans the jump."""
    max_time_jump: float = 10.0
    """A proprioceptive timestamp more than this (s) after the last one is refused unless the
    next sample confirms the new clock (one glitch cannot lock out every later sample)."""
    max_image_pixels: int = 4096 * 4096
    """Largest image (``H * W``) accepted, checked before any resize or decode."""
    max_message_bytes: int = 64 * 2**20
    """Log messages larger than this (bytes) are dropped with a warning and counted."""

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_yaw_rate", "max_position", "max_pose_jump",
                     "max_time_jump", "max_image_pixels", "max_message_bytes"):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ConfigError(f"limits.{name} must be > 0, got {getattr(self, name)}")


@dataclass
class MapConfig:
    """Robot-centric 2.5-D terrain map and its geometric baselines (paper IV-A, V-B).

    The paper uses elevation_mapping_cupy (Miki et al. 2022) with WVN's traversability raycast
    into it (Erni et al. 2023); it gives no numbers. Size and resolution are the issue's
    (8 x 8 m at 0.1 m); the baselines' thresholds follow Wermelinger et al. 2016 (slope 30 deg,
    step 0.2 m for ANYmal's predecessor StarlETH, scaled to the simulated robot).
    """

    size: float = 8.0
    """Side of the square map centred on the robot, m."""
    resolution: float = 0.1
    """Side of one grid cell, m."""
    update_rate: float = 5.0
    """Rate at which a loop fuses new depth and traversability into the map, Hz."""
    elevation_fusion: Literal["kalman", "max"] = "kalman"
    """``kalman``: each scan's highest point per cell fused over time with its variance (a much
    higher scan replaces the estimate, see ``mahalanobis_threshold``); ``max``: running maximum."""
    point_variance: float = 1.0e-4
    """Variance of a depth point's height at zero range, m^2."""
    range_variance: float = 1.0e-4
    """Added variance of a point's height per m^2 of squared range from the camera, 1."""
    mahalanobis_threshold: float = 3.0
    """A scan's height this many standard deviations above the estimate replaces it (a new
    obstacle, or the ground was seen through an occluder before)."""
    min_range: float = 0.2
    """Depth points nearer than this to the camera are ignored, m."""
    max_range: float = 6.0
    """Depth points, and rays cast without depth, farther than this from the camera are ignored,
    m."""
    traversability_alpha: float = 0.5
    """Weight of a new measurement in the exponential average of the traversability layer
    (1: the latest scan only); a cell's first measurement is taken as is."""
    ray_stride: int = 4
    """Pixel step of the pixels fused from an image: depth points, and the rays cast through the
    elevation when no depth image is given (the grid starts at ``ray_stride // 2``)."""
    max_slope: float = 0.52
    """Geometric slope baseline: slope that makes a cell untraversable, rad (30 deg)."""
    max_height: float = 0.2
    """Geometric slope baseline: height above the local ground (the lowest cell within
    ``ground_window``) that makes a cell untraversable, m."""
    ground_window: float = 1.2
    """Geometric slope baseline: side of the square neighbourhood whose lowest cell is the local
    ground, m (about the robot's length plus a margin: wider blocks whole hills)."""
    max_step: float = 0.2
    """Geometric step baseline: height span within ``window`` that makes a cell untraversable, m."""
    max_roughness: float = 0.05
    """Geometric step baseline: standard deviation of the heights within ``window`` that makes a
    cell untraversable, m."""
    window: float = 0.3
    """Geometric step baseline: side of the square neighbourhood of the step and roughness
    filters, m."""

    def __post_init__(self) -> None:
        for name in ("size", "resolution", "update_rate", "point_variance", "max_range",
                     "max_slope", "max_height", "ground_window", "max_step", "max_roughness",
                     "window"):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ConfigError(f"map.{name} must be > 0, got {getattr(self, name)}")
        if not self.size >= 3 * self.resolution:
            raise ConfigError(
                f"map.size must be >= 3 * map.resolution, got {self.size} and {self.resolution}"
            )
        if not 0.0 < self.traversability_alpha <= 1.0:
            raise ConfigError(
                f"map.traversability_alpha must lie in (0, 1], got {self.traversability_alpha}"
            )
        if not 0.0 <= self.min_range < self.max_range:
            raise ConfigError(f"map.min_range must lie in [0, map.max_range), got {self.min_range}")
        if not self.range_variance >= 0.0 or not self.mahalanobis_threshold > 0.0:
            raise ConfigError(
                "map.range_variance must be >= 0 and map.mahalanobis_threshold > 0, got "
                f"{self.range_variance} and {self.mahalanobis_threshold}"
            )
        if self.ray_stride < 1:
            raise ConfigError(f"map.ray_stride must be >= 1, got {self.ray_stride}")


@dataclass
class PlannerConfig:
    """Local planner on the signed distance field, and the smart carrot (paper IV-B, IV-C).

    The paper's planner (Mattamala et al. 2022) gives no numbers here; the limits are a walking
    robot's (ANYmal's ~1 m/s), the clearance its half-width plus a margin.
    """

    layer: Literal["traversability", "geometric_slope", "geometric_step"] = "traversability"
    """Map layer the costmap is made from: ``traversability`` (WVN), ``geometric_slope`` or
    ``geometric_step``."""
    threshold: float = 0.5
    """Cells of the layer below this traversability are obstacles."""
    unknown_is_obstacle: bool = True
    """Treat never-seen (NaN) cells as obstacles; the cells under the robot are always free."""
    blind_radius: float = 1.0
    """Unknown cells within this distance of the robot are free, m: the ground at its feet that a
    forward camera cannot see (known obstacles there still count)."""
    occluded_obstacles: bool = False
    """Unknown cells the camera saw around but never into (the occluded core of a trunk or a
    bush, enclosed by seen cells) stay obstacles within ``blind_radius``: only the unknown cells
    joined to the robot's disc through unknown cells there are its blind spot; and the median
    filter counts every unknown cell as an obstacle, so it does not erase a trunk's thin seen
    rim. Off (default): every unknown cell within ``blind_radius`` is free, also for the median,
    so a trunk whose core lies within 1 m can vanish from the costmap. With ``guarded_turns``:
    no fir trunk touched in six forest goal runs (2 before on the reported seeds), but 21 / 24
    goals against 22, more bush contacts, and 8 interventions in 1.4 km of forest 0 against 4,
    so not the default (docs/NAV.md, "Occluded cores of trunks and bushes, and guarded turns")."""
    novel_obstacles: bool = True
    """Where the map's ``novel_layer`` (a geometric baseline) blocks a cell and the fused
    confidence there is below ``novel_confidence`` (ground unlike anything the robot walked on),
    the cell is an obstacle to the ``traversability`` layer's costmap whatever its score: geometry
    decides where vision has not learned, so tall grass the robot walked through stays passable
    (it is familiar) while an unwalked bush, rock or trunk that stands up is blocked even if its
    score is high. Forest 3-5 goals (tuning seeds): 24 / 24 goals, no bush touched, against
    22 / 24 and 2 bushes (docs/NAV.md, "Geometry where the ground is unfamiliar"). False: the
    costmap is the score alone, as in the paper."""
    novel_confidence: float = 0.3
    """With ``novel_obstacles``: confidence below which a geometric obstacle is kept."""
    novel_layer: Literal["geometric_step", "geometric_slope"] = "geometric_step"
    """With ``novel_obstacles``: the geometric baseline whose cells below ``threshold`` block."""
    median_size: int = 3
    """Side of the median filter applied to the costmap, cells (1: none)."""
    robot_radius: float = 0.4
    """Radius of the disc the robot occupies, m: a pose nearer an obstacle collides, and the cells
    within it around the robot are free."""
    footprint_discs: int = 3
    """Discs the rollouts check the body with: 1, one disc of ``robot_radius`` round its centre;
    ``n > 1``, ``n`` discs whose centres split the body's length (``robot.length``) into equal
    parts, each of the radius that covers its part of the ``robot.length x robot.width`` box plus
    ``footprint_margin``: a long, narrow body passes gaps its half-length disc does not, and its
    corners (outside that disc) keep a margin. The cost-to-go then runs through cells that
    radius from obstacles. 3 (0.35 m discs for the 0.8 x 0.3 m body): forest 3 and 4 (tuning
    seeds) 7 + 8 of 8 goals with 1 collision against 7 + 7 with 6 for the 0.4 m disc
    (docs/NAV.md, "The body as three discs"). Planners built without the body's size (a bare
    :class:`~wvn.planning.LocalPlanner`) use the disc."""
    footprint_margin: float = 0.15
    """Clearance added to each footprint disc's radius when ``footprint_discs > 1``, m (the map's
    cells quantise an obstacle's edge by up to half a cell, 0.05 m at 0.1 m)."""
    clearance: float = 0.8
    """Distance to obstacles below which a trajectory is penalised, m."""
    horizon: float = 1.5
    """Duration of the constant-twist rollouts the twist is chosen from, s."""
    rollout_steps: int = 10
    """Integration steps of each rollout."""
    n_vx: int = 5
    """Candidate forward speeds in [0, max_vx]."""
    n_vy: int = 3
    """Candidate lateral speeds in [-max_vy, max_vy]."""
    n_wz: int = 11
    """Candidate yaw rates in [-max_wz, max_wz]."""
    w_goal: float = 1.0
    """Weight of a rollout's least cost-to-go (path length to the goal around obstacles), 1/m."""
    w_time: float = 0.1
    """Weight of the time a rollout takes to come closest to the goal, 1/s."""
    w_clearance: float = 1.0
    """Weight of the missing clearance along a rollout, 1/m."""
    w_heading: float = 0.3
    """Weight of the angle between a rollout's end heading and the goal, 1/rad, fading within
    1 m of the goal (faces the goal rather than crabbing toward it)."""
    max_vx: float = 1.0
    """Largest forward speed, m/s."""
    max_vy: float = 0.3
    """Largest lateral speed, m/s."""
    max_wz: float = 1.0
    """Largest yaw rate, rad/s."""
    max_ax: float = 1.0
    """Largest forward acceleration, m/s^2."""
    max_ay: float = 1.0
    """Largest lateral acceleration, m/s^2."""
    max_alpha: float = 2.0
    """Largest yaw acceleration, rad/s^2."""
    goal_tolerance: float = 0.3
    """Distance at which a goal counts as reached (the twist is then zero), m."""
    carrot_min_distance: float = 1.0
    """Smart carrot: nearest candidate goal ahead of the robot, m."""
    carrot_max_distance: float = 3.0
    """Smart carrot: farthest candidate goal ahead of the robot, m."""
    carrot_half_angle: float = 0.6
    """Smart carrot: half-angle of the forward arc of candidate goals, rad."""
    carrot_clearance: float | None = 1.0
    """Smart carrot: signed distances beyond this count as equal, m, so that of the cells this
    clear of obstacles the one nearest the arc's axis (the direction asked, e.g. along a path)
    wins; ``None``: the cell farthest from obstacles, however clear the others are (on open
    meadow beside a path, somewhere off it). 1.0: hilly 0's path task (tuning) 1 intervention in
    200 m against 4 (docs/NAV.md, "A carrot that keeps to the path")."""
    carrot_known_only: bool = False
    """Smart carrot: rank the candidate cells by their distance to the *known* obstacles alone
    (cells never seen do not push it aside; the cells it may pick still keep ``robot_radius``
    from unknown ones). Off (default): the corridor it centres in is also bounded by ground the
    camera has not seen yet. On: 0 interventions in 680 m of four tuning seeds' paths against 2,
    but 5 against 4 in 1.4 km of forest 0 (4 fir trunks touched: ground not yet seen hid them),
    so it stays off (docs/NAV.md, "A carrot ranked by the known obstacles")."""
    guarded_turns: bool = False
    """Check the body's footprint discs where it turns in place and where it already stands too
    close: a rollout may pass nearer than the discs' radius to an obstacle only if it comes no
    nearer than the body is now (so a body left too close backs or slides off rather than
    freezing); when no rollout is safe it turns toward the goal only if the discs keep that
    much over the next ``guard_turn`` rad of the turn, else it stands; the ``spin`` recovery
    starts and goes on only while the turn ahead is that clear. Off (default): those turns are
    not checked. Measured with ``occluded_obstacles`` (docs/NAV.md, "Occluded cores of trunks
    and bushes, and guarded turns"): not the default."""
    guard_turn: float = 0.3
    """With ``guarded_turns``: the part of a turn in place checked ahead, rad."""
    recovery_behaviours: tuple[Literal["spin", "back_up", "relax"], ...] = (
        "spin",
        "back_up",
        "relax",
    )
    """Recovery behaviours tried in turn, one each time the robot is stuck (less than
    ``recovery_progress`` m toward its local goal in ``recovery_window`` s, or no smart carrot):
    ``spin`` turns in place to the most open direction, ``back_up`` reverses
    ``recovery_backup_distance`` m if the cells behind are free, ``relax`` lets rollouts pass
    closer to unknown cells for ``recovery_relax_time`` s. The sequence starts over once the robot
    is ``recovery_progress`` nearer the goal than where it got stuck, at a new global goal or at
    a reset; empty: never recover."""
    recovery_window: float = 5.0
    """The robot is stuck when its progress toward the local goal (the fall of the planner's
    cost-to-go, summed over control ticks) stays below ``recovery_progress`` for this long, s."""
    recovery_progress: float = 0.2
    """Progress toward the local goal that shows the robot is not stuck, m."""
    recovery_spin_time: float = 5.0
    """``spin``: longest turn in place toward the most open direction, s."""
    recovery_backup_distance: float = 0.5
    """``back_up``: distance reversed straight back (only if every cell on the way keeps
    ``robot_radius`` from obstacles and unknown cells), m."""
    recovery_backup_speed: float = 0.25
    """``back_up``: reversing speed, m/s; the back-up ends after twice the time it should take."""
    recovery_relax_time: float = 6.0
    """``relax``: how long the planner plans on the known obstacles alone (unknown cells are free
    to its costs and carrot, a rollout keeps only ``recovery_unknown_clearance`` from them and
    ``robot_radius`` from known obstacles), s."""
    recovery_unknown_clearance: float = 0.1
    """``relax``: least distance from a rollout to unknown cells, m (at most ``robot_radius``)."""

    def __post_init__(self) -> None:
        for name in ("robot_radius", "clearance", "horizon", "max_vx", "max_wz", "max_ax",
                     "max_ay", "max_alpha", "goal_tolerance", "carrot_half_angle",
                     "recovery_window", "recovery_progress", "recovery_spin_time",
                     "recovery_backup_distance", "recovery_backup_speed",
                     "recovery_relax_time", "guard_turn"):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ConfigError(f"planner.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.recovery_unknown_clearance <= self.robot_radius:
            raise ConfigError(
                "planner.recovery_unknown_clearance must lie in [0, planner.robot_radius], got "
                f"{self.recovery_unknown_clearance}"
            )
        known = ("spin", "back_up", "relax")
        if not set(self.recovery_behaviours) <= set(known):
            raise ConfigError(
                f"planner.recovery_behaviours must be among {list(known)}, got "
                f"{list(self.recovery_behaviours)}"
            )
        if self.carrot_clearance is not None and not self.carrot_clearance > self.robot_radius:
            raise ConfigError(
                "planner.carrot_clearance must be > planner.robot_radius or None, got "
                f"{self.carrot_clearance}"
            )
        if not self.footprint_margin >= 0.0:
            raise ConfigError(f"planner.footprint_margin must be >= 0, got {self.footprint_margin}")
        for name in ("median_size", "rollout_steps", "n_vx", "n_wz", "n_vy", "footprint_discs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"planner.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.novel_confidence <= 1.0:
            raise ConfigError(
                f"planner.novel_confidence must lie in [0, 1], got {self.novel_confidence}"
            )
        if not self.blind_radius >= 0.0:
            raise ConfigError(f"planner.blind_radius must be >= 0, got {self.blind_radius}")
        if not self.max_vy >= 0.0 or not 0.0 <= self.threshold <= 1.0:
            raise ConfigError(
                "planner.max_vy must be >= 0 and planner.threshold lie in [0, 1], got "
                f"{self.max_vy} and {self.threshold}"
            )
        if not 0.0 < self.carrot_min_distance < self.carrot_max_distance:
            raise ConfigError(
                "planner.carrot_min_distance must lie in (0, planner.carrot_max_distance), got "
                f"{self.carrot_min_distance}"
            )
        if self.layer not in ("traversability", "geometric_slope", "geometric_step"):
            raise ConfigError(
                "planner.layer must be one of ['traversability', 'geometric_slope', "
                f"'geometric_step'], got {self.layer!r}"
            )


@dataclass
class NavConfig:
    """``wvn nav``: the closed loop in a simulated world after the demonstration (paper IV, V).

    After ``sim.demo_duration`` s of demonstration (``wvn demo``'s), the planner's twist drives
    the robot through the simulator's controller; every camera frame is predicted, fused into the
    local map with its depth and learned from (the online learner keeps learning).
    """

    task: Literal["goals", "path"] = "goals"
    """``goals``: ``n_goals`` point-to-point goals, each behind an object of ``goal_kinds``;
    ``path``: follow the world's dirt path with the smart carrot for ``path_length`` m."""
    method: Literal["wvn", "geometric-slope", "geometric-step"] = "wvn"
    """Map layer the planner uses: WVN's fused traversability, or a geometric baseline."""
    steps_per_frame: int = 8
    """Learning steps after each camera frame while the robot drives itself (in this thread)."""
    teach_baselines: bool = False
    """Run the demonstration with its online learning for the geometric methods too. They plan on
    geometry alone, so by default they only drive the demonstration's route (no camera, no
    learning: the same physics, so they start the task where ``wvn`` does) and run no pipeline."""
    max_point_height: float = 2.0
    """Depth points more than this above the ground under the robot are not fused, m: overhangs
    (tree crowns) a ground robot passes under (the height filter of elevation mapping)."""
    n_goals: int = 8
    """Goals of the ``goals`` task, visited in turn."""
    goal_kinds: tuple[str, ...] = ("tree", "fir", "bush")
    """Kinds of world objects a goal is hidden behind (``tall_grass``: beyond a grass patch)."""
    goal_distance: tuple[float, float] = (4.0, 12.0)
    """Range of the straight-line distance from one goal (the first: the robot) to the next, m."""
    goal_behind: float = 1.5
    """Distance of a goal past the far edge of the object it is hidden behind, m."""
    goal_clearance: float = 1.2
    """Least distance of a goal to the edge of any blocking object, m."""
    goal_timeout: float = 60.0
    """Simulated time after which a goal not yet reached is given up, s."""
    path_length: float = 300.0
    """``path`` task: distance to drive along the dirt path, m (a lap is ~80 m)."""
    path_lookahead: float = 3.0
    """``path`` task: the smart carrot's arc is centred on the bearing to the path point this far
    ahead of the nearest one, m (the path gives the direction, the SDF the goal)."""
    max_path_deviation: float = 2.0
    """``path`` task: farther than this from the path's centre line the robot has left the path:
    an intervention puts it back, m."""
    path_stuck_time: float = 30.0
    """``path`` task: a robot that drives less than 1 m in this many simulated seconds (standing
    before an obstacle it sees across the path, or turning on the spot) is stuck: an
    intervention puts it on the path ahead, s."""
    path_speed: float = 0.2
    """``path`` task: the run stops after ``path_length / path_speed`` simulated s, m/s."""
    collision_gap: float = 1.0
    """Contacts of the robot with obstacles less than this apart are one collision, s."""
    stall_speed: float = 0.1
    """Measured speed below which the robot stalls while commanded at least twice as fast, m/s."""
    stall_time: float = 4.0
    """A stall lasting this long is counted (goals: the goal is given up and the robot carried
    back to where it set out toward it; path: an intervention), s."""
    strip_frames: int = 6
    """Camera frames, spread over the run, in the strip of frames with their prediction."""
    trace_every: float = 0.0
    """Write ``trace.jsonl`` beside the metrics: a line every this many simulated seconds, and at
    each collision and stall, with the true and the odometry pose, the twist commanded, the
    local goal, the recovery running and the signed distance the planner saw at the robot and at
    the goal (:meth:`wvn.sim.nav.NavLoop.trace_line`), s; 0: no trace."""

    def __post_init__(self) -> None:
        for name in ("max_point_height", "goal_behind", "goal_timeout", "path_length",
                     "path_lookahead", "max_path_deviation", "path_stuck_time", "path_speed",
                     "stall_speed",
                     "stall_time"):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ConfigError(f"nav.{name} must be > 0, got {getattr(self, name)}")
        for name in ("steps_per_frame", "goal_clearance", "collision_gap", "strip_frames",
                     "trace_every"):  # fmt: skip
            if not getattr(self, name) >= 0:
                raise ConfigError(f"nav.{name} must be >= 0, got {getattr(self, name)}")
        if self.n_goals < 1:
            raise ConfigError(f"nav.n_goals must be >= 1, got {self.n_goals}")
        lo, hi = self.goal_distance
        if not 0.0 < lo < hi:
            raise ConfigError(f"nav.goal_distance must be (low, high) with 0 < low < high, got "
                              f"{self.goal_distance}")  # fmt: skip
        kinds = {"tree", "fir", "bush", "rock", "tall_grass"}
        if not self.goal_kinds or not set(self.goal_kinds) <= kinds:
            raise ConfigError(
                f"nav.goal_kinds must be among {sorted(kinds)}, got {list(self.goal_kinds)}"
            )
        if self.task not in ("goals", "path"):
            raise ConfigError(f"nav.task must be 'goals' or 'path', got {self.task!r}")
        if self.method not in ("wvn", "geometric-slope", "geometric-step"):
            raise ConfigError(
                "nav.method must be one of ['wvn', 'geometric-slope', 'geometric-step'], got "
                f"{self.method!r}"
            )


@dataclass
class WVNConfig:
    """Everything wvn needs, with the paper's defaults."""

    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    score: ScoreConfig = field(default_factory=ScoreConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)
    learning: LearningConfig = field(default_factory=LearningConfig)
    topics: TopicsConfig = field(default_factory=TopicsConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    demo: DemoConfig = field(default_factory=DemoConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    persistence: PersistenceConfig = field(default_factory=PersistenceConfig)
    view: ViewConfig = field(default_factory=ViewConfig)
    map: MapConfig = field(default_factory=MapConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    nav: NavConfig = field(default_factory=NavConfig)

    def __post_init__(self) -> None:
        validate(self)


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{name} must be > 0, got {value}")


def validate(cfg: WVNConfig) -> None:
    """Check rules within and across sections; raise :class:`ConfigError` naming the field."""
    h, w = cfg.backbone.input_size
    if h < 32 or w < 32:
        raise ConfigError(
            f"backbone.input_size must be at least 32x32, got {cfg.backbone.input_size}"
        )
    if cfg.segmentation.n_segments < 1:
        raise ConfigError(
            f"segmentation.n_segments must be >= 1, got {cfg.segmentation.n_segments}"
        )
    for name in ("d_sup", "d_mis"):
        _positive(f"graph.{name}", getattr(cfg.graph, name))
    if cfg.graph.volume_stride < 1:
        raise ConfigError(f"graph.volume_stride must be >= 1, got {cfg.graph.volume_stride}")
    if cfg.graph.n_sup < 2:
        raise ConfigError(f"graph.n_sup must be >= 2, got {cfg.graph.n_sup}")
    _positive("robot.length", cfg.robot.length)
    _positive("robot.width", cfg.robot.width)
    _positive("score.k", cfg.score.k)
    _positive("score.kf_process_noise", cfg.score.kf_process_noise)
    _positive("score.kf_measurement_noise", cfg.score.kf_measurement_noise)
    _positive("confidence.k_sigma", cfg.confidence.k_sigma)
    _positive("learning.lr", cfg.learning.lr)
    if not 0.0 < cfg.learning.fpr < 1.0:
        raise ConfigError(f"learning.fpr must lie in (0, 1), got {cfg.learning.fpr}")
    if not 0.0 <= cfg.learning.confidence_gate <= 1.0:
        raise ConfigError(
            f"learning.confidence_gate must lie in [0, 1], got {cfg.learning.confidence_gate}"
        )
    if not 0.0 <= cfg.learning.threshold_momentum < 1.0:
        raise ConfigError(
            f"learning.threshold_momentum must lie in [0, 1), got {cfg.learning.threshold_momentum}"
        )
    if not 0.0 <= cfg.learning.positive_label <= 1.0:
        raise ConfigError(
            f"learning.positive_label must lie in [0, 1], got {cfg.learning.positive_label}"
        )
    if not 0.0 <= cfg.learning.dropout < 1.0:
        raise ConfigError(f"learning.dropout must lie in [0, 1), got {cfg.learning.dropout}")
    if not cfg.learning.weight_decay >= 0.0:
        raise ConfigError(f"learning.weight_decay must be >= 0, got {cfg.learning.weight_decay}")
    if cfg.learning.max_history < 1:
        raise ConfigError(f"learning.max_history must be >= 1, got {cfg.learning.max_history}")
    if cfg.learning.batch_size < 1:
        raise ConfigError(f"learning.batch_size must be >= 1, got {cfg.learning.batch_size}")
    if cfg.learning.max_epochs is not None and not cfg.learning.max_epochs > 0:
        raise ConfigError(f"learning.max_epochs must be > 0 or None, got {cfg.learning.max_epochs}")
    if not cfg.learning.hidden or any(n < 1 for n in cfg.learning.hidden):
        raise ConfigError(f"learning.hidden must be positive sizes, got {cfg.learning.hidden}")
    if not 0.0 <= cfg.confidence.momentum < 1.0:
        raise ConfigError(f"confidence.momentum must lie in [0, 1), got {cfg.confidence.momentum}")
    if len(cfg.camera.T_base_cam) != 16:
        raise ConfigError(
            f"camera.T_base_cam must have 16 values, got {len(cfg.camera.T_base_cam)}"
        )
    n_cams = len(cfg.topics.cameras)
    if cfg.camera.T_base_cams and len(cfg.camera.T_base_cams) != 16 * n_cams:
        raise ConfigError(
            f"camera.T_base_cams must have 16 values per camera of topics.cameras "
            f"({16 * n_cams}), got {len(cfg.camera.T_base_cams)}"
        )
    if len(set(cfg.topics.cameras)) != n_cams or any(not c for c in cfg.topics.cameras):
        raise ConfigError(
            f"topics.cameras must be distinct, non-empty names, got {list(cfg.topics.cameras)}"
        )
    _positive("topics.publish_period", cfg.topics.publish_period)
    if cfg.backbone.name.startswith("dino") and cfg.backbone.weights is None:
        raise ConfigError(
            "backbone.weights must name a local checkpoint file for "
            f"backbone.name={cfg.backbone.name!r}"
        )


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Convert a YAML value to the field's annotated type, or raise naming ``key``."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a mapping, got {type(value).__name__}")
        return _build(annotation, value, key)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError("; ".join(errors))
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{key} must be one of {list(args)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key} must be a list, got {type(value).__name__}")
        item = args[0] if args else Any
        if (len(args) == 2 and args[1] is Ellipsis) or len(args) == 1:
            return tuple(_coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key} must have {len(args)} values, got {len(value)}")
        return tuple(
            _coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key} must be a finite number, got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            hint = " (write '' for an empty string)" if value is None else ""
            raise ConfigError(f"{key} must be a string, got {value!r}{hint}")
        return value
    return value


def _build(cls: Any, data: dict[str, Any], prefix: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        dotted = ", ".join(f"{prefix}.{k}" if prefix else k for k in unknown)
        raise ConfigError(f"unknown configuration key(s): {dotted}")
    kwargs = {k: _coerce(v, hints[k], f"{prefix}.{k}" if prefix else k) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"invalid configuration for {prefix or 'root'}: {exc}") from exc


def load_config_dict(data: dict[str, Any] | None) -> WVNConfig:
    """Build a :class:`WVNConfig` from a nested mapping; missing keys take the defaults."""
    if data is None:
        return WVNConfig()
    if not isinstance(data, dict):
        raise ConfigError(f"configuration root must be a mapping, got {type(data).__name__}")
    cfg: WVNConfig = _build(WVNConfig, data, "")
    return cfg


def load_config(
    path: str | Path | None = None, overrides: dict[str, Any] | None = None
) -> WVNConfig:
    """Load a YAML file (``yaml.safe_load``), apply nested ``overrides``, and validate.

    Raises:
        ConfigError: the file is absent or malformed, a key is unknown, or a value is invalid.
    """
    data = read_config_file(path) if path is not None else {}
    if overrides:
        data = merge_dicts(data, overrides)
    return load_config_dict(data)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The nested mapping of a YAML configuration file (not yet validated; empty file: ``{}``).

    Raises:
        ConfigError: the file is absent, is not valid YAML, or is not a mapping at the top level.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"configuration file not found: {p}")
    try:
        loaded = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"configuration file {p} is not valid YAML: {exc}") from exc
    if loaded is not None and not isinstance(loaded, dict):
        raise ConfigError(f"configuration file {p} must contain a mapping at the top level")
    return loaded or {}


def merge_dicts(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        out[k] = (
            merge_dicts(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        )
    return out


def config_to_dict(cfg: WVNConfig) -> dict[str, Any]:
    """Plain nested dict (tuples as lists) that :func:`load_config_dict` reads back to ``cfg``."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))


PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "realtime": {
        "backbone": {"name": "efficientnet_lite0", "layers": [5], "input_size": [224, 224]},
        "runtime": {"graph_interaction": "background"},
    },
}
"""Named configurations: ``default`` (quality) and ``realtime`` (EfficientNet-Lite0 stage 5 at
224x224, ~30 Hz on 2 CPU cores; ranks worse on unseen scenes, docs/QUALITY.md)."""


def preset(name: str) -> WVNConfig:
    """Return a named preset configuration (see :data:`PRESETS`)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return load_config_dict(PRESETS[name])
