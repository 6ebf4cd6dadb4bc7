"""Live view and exported outputs (docs/VIEW.md): where ``wvn run``, ``wvn demo`` and the ROS
node send what they predict, beside their own outputs.

A :class:`Sink` takes each camera's predictions, the robot's score, the graphs and the local map.
:func:`open_outputs` builds the sinks a :class:`~wvn.config.ViewConfig` asks for:
:class:`~wvn.view.rerun_sink.RerunSink` (``view.backend: rerun``; imports ``rerun-sdk``, the
optional extra ``view``) and :class:`~wvn.view.mcap_sink.McapSink` (``view.mcap``; rosbags).
Nothing here is imported by the core pipeline, and rerun is imported only when asked for.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from wvn.config import ViewConfig, WVNConfig

if TYPE_CHECKING:
    from wvn.geometry import CameraInfo
    from wvn.pipeline import Prediction, WVNPipeline

__all__ = ["GraphView", "MapView", "Outputs", "Sink", "graph_view", "open_outputs"]


@dataclass(frozen=True)
class GraphView:
    """The graphs of a pipeline at one moment, as arrays (oldest node first)."""

    supervision_poses: NDArray[np.float64]
    """``(N, 4, 4)`` base poses of the supervision graph's nodes."""
    supervision_stamps: NDArray[np.float64]
    supervision_scores: NDArray[np.float64]
    mission_poses: NDArray[np.float64]
    """``(M, 4, 4)`` base poses of the mission graph's nodes."""
    mission_stamps: NDArray[np.float64]
    polygons: NDArray[np.float64]
    """``(P, 4, 3)`` footprint polygons of the supervision track (world frame)."""
    polygon_scores: NDArray[np.float64]
    """``(P,)`` their scores in ``[0, 1]``."""


@dataclass(frozen=True)
class MapView:
    """The local traversability map: ``traversability`` ``(n, n)`` (axis 0 along world x, NaN
    unknown), the world ``(x, y)`` of cell ``[0, 0]``'s corner, the cell size in m."""

    traversability: NDArray[np.float64]
    origin_xy: NDArray[np.float64]
    resolution: float
    z: float = 0.0
    """Height the map is drawn at (world z), m."""


def graph_view(pipe: WVNPipeline, cfg: WVNConfig) -> GraphView:
    """One snapshot of ``pipe``'s supervision and mission graphs and footprint track."""
    from wvn.supervision.footprint import footprint_track

    sup = pipe.supervision_graph.nodes()
    poses = np.array([n.T_world_base for n in sup], dtype=np.float64).reshape(-1, 4, 4)
    scores = np.array([n.score for n in sup], dtype=np.float64)
    polygons, poly_scores = footprint_track(poses, scores, cfg.robot)
    mission = pipe.mission_graph.nodes()
    return GraphView(
        supervision_poses=poses,
        supervision_stamps=np.array([n.t for n in sup], dtype=np.float64),
        supervision_scores=scores,
        mission_poses=np.array([n.T_world_base for n in mission], np.float64).reshape(-1, 4, 4),
        mission_stamps=np.array([n.t for n in mission], dtype=np.float64),
        polygons=np.asarray(polygons, np.float64).reshape(-1, 4, 3),
        polygon_scores=np.asarray(poly_scores, np.float64).reshape(-1),
    )


class Sink(Protocol):
    """Where predictions go beside a command's own outputs."""

    def image(
        self,
        t: float,
        camera: int,
        rgb: NDArray[np.uint8],
        pred: Prediction,
        info: CameraInfo,
        T_world_base: NDArray[np.float64],
    ) -> None:
        """Camera ``camera``'s image at ``t`` (s), its prediction, intrinsics and base pose."""

    def score(self, t: float, score: float) -> None:
        """The robot's instantaneous traversability score at ``t``."""

    def graphs(self, t: float, graphs: GraphView) -> None:
        """The graphs and footprints as of ``t``."""

    def local_map(self, t: float, m: MapView) -> None:
        """The local traversability map as of ``t``."""

    def close(self) -> None:
        """Finish the output (idempotent)."""


@dataclass
class Outputs:
    """The sinks of one run, with the pacing of images and graphs shared by all of them."""

    sinks: list[Sink] = field(default_factory=list)
    image_every: int = 1
    graph_period: float = 1.0
    """Seconds of mission time between two :meth:`graphs_due`."""
    _images: dict[int, int] = field(default_factory=dict)
    _last_graphs: float | None = None

    def __bool__(self) -> bool:
        return bool(self.sinks)

    def image(
        self,
        t: float,
        camera: int,
        rgb: NDArray[np.uint8],
        pred: Prediction,
        info: CameraInfo,
        T_world_base: NDArray[np.float64],
    ) -> None:
        """Send every ``image_every``-th image of ``camera`` to the sinks."""
        k = self._images.get(camera, 0)
        self._images[camera] = k + 1
        if k % self.image_every == 0:
            for s in self.sinks:
                s.image(t, camera, rgb, pred, info, T_world_base)

    def score(self, t: float, score: float) -> None:
        for s in self.sinks:
            s.score(t, score)

    def graphs_due(self, t: float) -> bool:
        """Whether ``graph_period`` s passed since the graphs were last sent (then they are)."""
        if not self.sinks:
            return False
        # a hair's tolerance: images 0.5 s apart are due every 1.0 s despite rounding
        if self._last_graphs is not None and t - self._last_graphs < self.graph_period - 1e-6:
            return False
        self._last_graphs = t
        return True

    def graphs(self, t: float, graphs: GraphView) -> None:
        for s in self.sinks:
            s.graphs(t, graphs)

    def local_map(self, t: float, m: MapView) -> None:
        for s in self.sinks:
            s.local_map(t, m)

    def close(self) -> None:
        """Close every sink (all of them, even when one fails; the first error is raised)."""
        error: BaseException | None = None
        for s in self.sinks:
            try:
                s.close()
            except Exception as exc:  # the others must still be closed
                error = error or exc
        self.sinks = []
        if error is not None:
            raise error


def open_outputs(
    cfg: WVNConfig,
    application: str,
    mcap_dir: str | Path | None = None,
    view: ViewConfig | None = None,
) -> Outputs:
    """The sinks ``view`` (default ``cfg.view``) asks for.

    Args:
        cfg: the run's configuration (topic and frame names; graph period
            ``topics.publish_period``).
        application: rerun application id (``wvn_run``, ``wvn_demo``, ``wvn_ros2``).
        mcap_dir: the bag folder to write with ``view.mcap`` (``None``: no MCAP, whatever
            ``view.mcap`` says: only ``wvn run`` writes one).
        view: the view settings, when not ``cfg.view``.

    Raises:
        ConfigError: ``backend: rerun`` without ``rerun-sdk`` installed.
        LogError: the MCAP folder exists or cannot be created.
    """
    v = view or cfg.view
    out = Outputs(image_every=v.image_every, graph_period=cfg.topics.publish_period)
    try:
        if v.backend == "rerun":
            from wvn.view.rerun_sink import RerunSink

            out.sinks.append(RerunSink(v, cfg, application))
        if v.mcap and mcap_dir is not None:
            from wvn.view.mcap_sink import McapSink

            out.sinks.append(McapSink(Path(mcap_dir), cfg))
    except BaseException:
        out.close()
        raise
    return out
