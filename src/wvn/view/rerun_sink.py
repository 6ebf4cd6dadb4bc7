"""The rerun live view (``view.backend: rerun``; docs/VIEW.md lists the entities).

Needs ``rerun-sdk`` (``pip install -e '.[view]'``). The recording is streamed to a running
viewer (``view.url``) or written to an ``.rrd`` file (``view.rrd``). Every entity is logged on
the timeline ``time``: the mission time in seconds (a duration; a timestamp when the stamps are
wall-clock times, as on a robot).
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from wvn.config import ViewConfig, WVNConfig
from wvn.errors import ConfigError
from wvn.view import GraphView, MapView
from wvn.view.arrays import footprint_triangles, occupancy_values, overlay_rgb

if TYPE_CHECKING:
    from wvn.geometry import CameraInfo
    from wvn.pipeline import Prediction

try:
    import rerun as rr
except ImportError as _exc:  # pragma: no cover - exercised where rerun-sdk is absent
    raise ConfigError("view.backend 'rerun' needs rerun-sdk: pip install -e '.[view]'") from _exc

__all__ = ["TIMELINE", "RerunSink", "entity_paths"]

TIMELINE = "time"
"""The timeline every entity is logged on."""

_WALL_CLOCK_S = 1e8
"""Stamps above this many seconds are wall-clock times (logged as timestamps)."""

_LOG = logging.getLogger(__name__)
_FLUSH_TIMEOUT_S = 5.0
"""Seconds :meth:`RerunSink.close` waits for the data to reach the viewer or the file."""

_MASK_CLASSES = [(0, "untraversable", (220, 40, 40)), (1, "traversable", (40, 200, 60))]
_JPEG_QUALITY = 90


def entity_paths(cameras: int, local_map: bool) -> list[str]:
    """The entities a :class:`RerunSink` logs for ``cameras`` cameras (docs/VIEW.md)."""
    per_camera = [
        p
        for i in range(cameras)
        for p in (
            f"world/camera{i}",
            f"world/camera{i}/image",
            f"camera{i}/overlay",
            f"camera{i}/traversability",
            f"camera{i}/confidence",
            f"camera{i}/mask",
        )
    ]
    world = ["world/robot", "world/supervision_graph", "world/mission_graph", "world/footprints"]
    plots = ["plots/score", "plots/threshold"]
    return [*per_camera, *world, *(["world/local_map"] if local_map else []), *plots]


class RerunSink:
    """Logs a run's predictions, graphs, footprints and map to rerun.

    Raises:
        ConfigError: rerun-sdk is not installed (at import), or the ``.rrd`` file cannot be
            created.
    """

    def __init__(self, view: ViewConfig, cfg: WVNConfig, application: str) -> None:
        self.cfg = cfg
        self.rec = rr.RecordingStream(application)
        self._cameras: set[int] = set()
        self._wall_clock: bool | None = None
        self._lock = threading.Lock()
        if view.rrd:
            path = Path(view.rrd)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                self.rec.save(path)
            except (OSError, RuntimeError) as exc:
                raise ConfigError(f"view.rrd: cannot write {path}: {exc}") from exc
        else:
            self.rec.connect_grpc(view.url)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._closed = False

    # ------------------------------------------------------------------ time
    def _at(self, t: float) -> None:
        """Set the timeline of the calling thread (rerun's time is per thread)."""
        if self._wall_clock is None:
            self._wall_clock = t > _WALL_CLOCK_S
        if self._wall_clock:
            self.rec.set_time(TIMELINE, timestamp=t)
        else:
            self.rec.set_time(TIMELINE, duration=t)

    # ------------------------------------------------------------------ sink
    def _first_image(self, camera: int) -> None:
        if camera in self._cameras:
            return
        self._cameras.add(camera)
        self.rec.log(f"camera{camera}", rr.AnnotationContext(_MASK_CLASSES), static=True)

    def image(
        self,
        t: float,
        camera: int,
        rgb: NDArray[np.uint8],
        pred: Prediction,
        info: CameraInfo,
        T_world_base: NDArray[np.float64],
    ) -> None:
        with self._lock:
            self._at(t)
            self._first_image(camera)
            self._log_camera(camera, info, T_world_base, rgb)
            c = f"camera{camera}"
            overlay = overlay_rgb(rgb, pred.traversability, pred.traversable)
            self.rec.log(f"{c}/overlay", rr.Image(overlay).compress(jpeg_quality=_JPEG_QUALITY))
            self.rec.log(f"{c}/traversability", _unit_image(pred.traversability, "Turbo"))
            self.rec.log(f"{c}/confidence", _unit_image(pred.confidence, "Viridis"))
            self.rec.log(f"{c}/mask", rr.SegmentationImage(pred.traversable.astype(np.uint8)))
            self.rec.log("plots/threshold", rr.Scalars(float(pred.threshold)))

    def _log_camera(
        self, camera: int, info: CameraInfo, T_world_base: NDArray[np.float64], rgb: Any
    ) -> None:
        """The robot, the camera's pose and frustum in the world, and its image on it."""
        self.rec.log("world/robot", _transform(T_world_base))
        T_world_cam = T_world_base @ info.T_base_cam
        base = f"world/camera{camera}"
        self.rec.log(base, _transform(T_world_cam))
        self.rec.log(
            base,
            rr.Pinhole(
                image_from_camera=info.K, width=info.width, height=info.height,
                camera_xyz=rr.ViewCoordinates.RDF,
            ),
        )  # fmt: skip
        self.rec.log(f"{base}/image", rr.Image(rgb).compress(jpeg_quality=_JPEG_QUALITY))

    def score(self, t: float, score: float) -> None:
        with self._lock:
            self._at(t)
            self.rec.log("plots/score", rr.Scalars(float(score)))

    def graphs(self, t: float, graphs: GraphView) -> None:
        with self._lock:
            self._at(t)
            sup = graphs.supervision_poses[:, :3, 3]
            self.rec.log(
                "world/supervision_graph",
                rr.LineStrips3D([sup], colors=[(250, 200, 40)], radii=0.02),
            )
            mis = graphs.mission_poses[:, :3, 3]
            self.rec.log("world/mission_graph", rr.Points3D(mis, colors=(60, 140, 255), radii=0.05))
            self._log_footprints(graphs)

    def _log_footprints(self, graphs: GraphView) -> None:
        if len(graphs.polygons) == 0:
            self.rec.log("world/footprints", rr.Clear(recursive=False))
            return
        points, colours = footprint_triangles(graphs.polygons, graphs.polygon_scores)
        self.rec.log(
            "world/footprints",
            rr.Mesh3D(
                vertex_positions=points,
                triangle_indices=np.arange(len(points), dtype=np.uint32).reshape(-1, 3),
                vertex_colors=np.round(colours * 255.0).astype(np.uint8),
            ),
        )

    def local_map(self, t: float, m: MapView) -> None:
        """The map as a rerun ``GridMap`` with ROS occupancy values (RViz map colours)."""
        with self._lock:
            self._at(t)
            occ = np.ascontiguousarray(occupancy_values(m.traversability).T)  # row = y
            h, w = occ.shape
            fmt = rr.components.ImageFormat(
                width=w, height=h, color_model="L", channel_datatype="U8"
            )
            self.rec.log(
                "world/local_map",
                rr.GridMap(
                    data=occ.view(np.uint8).tobytes(), format=fmt, cell_size=m.resolution,
                    translation=[float(m.origin_xy[0]), float(m.origin_xy[1]), m.z],
                    colormap=rr.components.Colormap.RvizMap,
                ),
            )  # fmt: skip

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
        except RuntimeError as exc:  # no viewer at view.url: the run's own outputs still count
            _LOG.warning("rerun view: %s; the data not yet sent is dropped", exc)
        self.rec.disconnect()


def _unit_image(values: NDArray[np.float32], colormap: Any) -> Any:
    """A ``[0, 1]`` float image shown through ``colormap`` (rerun's depth image, 1 m = 1)."""
    arr = np.nan_to_num(np.asarray(values, np.float32), nan=0.0)
    return rr.DepthImage(arr, meter=1.0, colormap=colormap, depth_range=(0.0, 1.0))


def _transform(T: NDArray[np.float64]) -> Any:
    return rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])
