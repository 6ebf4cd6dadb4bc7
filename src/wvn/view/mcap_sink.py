"""``wvn run``'s outputs as a ROS 2 bag with MCAP storage (``view.mcap``; docs/VIEW.md).

Standard messages on the ROS node's output topics (docs/ROS2.md), so Foxglove, ``ros2 bag play``
and RViz show them as they show the node's: per camera the traversability and confidence
(``sensor_msgs/Image`` 32FC1), the mask (mono8) and the overlay (rgb8), stamped with the input
image's time and ``topics.camera_frame``; the score (``std_msgs/Float32``); the graphs
(``nav_msgs/Path``), the footprints (``visualization_msgs/MarkerArray``) and the local map
(``nav_msgs/OccupancyGrid``) in ``topics.world_frame``. Written with rosbags (no ROS needed);
the message definitions are embedded in the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from wvn.config import WVNConfig
from wvn.io.errors import LogError
from wvn.io.messages import pose_to_ros, seconds_to_ns
from wvn.view import GraphView, MapView
from wvn.view.arrays import footprint_triangles, occupancy_values, overlay_rgb

if TYPE_CHECKING:
    from wvn.geometry import CameraInfo
    from wvn.pipeline import Prediction

__all__ = ["McapSink", "output_topics"]

_IMAGE = "sensor_msgs/msg/Image"


def output_topics(cfg: WVNConfig, camera: int) -> dict[str, str]:
    """Topic of each image output of ``camera`` (as the ROS node names them)."""
    tp = cfg.topics
    if not tp.cameras:
        return {"traversability": tp.traversability, "confidence": tp.confidence,
                "mask": tp.mask, "overlay": tp.overlay}  # fmt: skip
    ns = tp.cameras[camera].rstrip("/")
    return {"traversability": f"{ns}/traversability", "confidence": f"{ns}/confidence",
            "mask": f"{ns}/traversable", "overlay": f"{ns}/overlay"}  # fmt: skip


class McapSink:
    """Writes the outputs to the new bag folder ``path`` (MCAP storage, rosbag2 version 9).

    Raises:
        LogError: ``path`` exists or cannot be created.
    """

    def __init__(self, path: Path, cfg: WVNConfig) -> None:
        if path.exists():
            raise LogError(f"the MCAP output {path} exists already; it is only created new")
        self.path, self.cfg = path, cfg
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        self._writer: Writer | None = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise LogError(f"cannot create the MCAP output {path}: {exc}") from exc
        self._conns: dict[str, Connection] = {}
        self.counts: dict[str, int] = {}
        """Messages written per topic."""

    # ------------------------------------------------------------------ writing
    def _write(self, topic: str, msgtype: str, msg: Any, t: float) -> None:
        if self._writer is None or not topic:
            return
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.ts)
            self._conns[topic] = conn
        self._writer.write(conn, seconds_to_ns(t), self.ts.serialize_cdr(msg, msgtype))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _header(self, t: float, frame: str) -> Any:
        sec, nanosec = divmod(seconds_to_ns(t), 10**9)
        stamp = self.ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        return self.ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def _image(self, t: float, pixels: NDArray[Any], encoding: str, bytes_per_px: int) -> Any:
        h, w = pixels.shape[:2]
        return self.ts.types[_IMAGE](
            header=self._header(t, self.cfg.topics.camera_frame), height=h, width=w,
            encoding=encoding, is_bigendian=0, step=bytes_per_px * w,
            data=np.ascontiguousarray(pixels).view(np.uint8).reshape(-1),
        )  # fmt: skip

    # ------------------------------------------------------------------ sink
    def image(
        self,
        t: float,
        camera: int,
        rgb: NDArray[np.uint8],
        pred: Prediction,
        info: CameraInfo,
        T_world_base: NDArray[np.float64],
    ) -> None:
        topics = output_topics(self.cfg, camera)
        trav = np.asarray(pred.traversability, "<f4")
        conf = np.asarray(pred.confidence, "<f4")
        mask = pred.traversable.astype(np.uint8) * np.uint8(255)
        overlay = overlay_rgb(rgb, pred.traversability, pred.traversable)
        self._write(topics["traversability"], _IMAGE, self._image(t, trav, "32FC1", 4), t)
        self._write(topics["confidence"], _IMAGE, self._image(t, conf, "32FC1", 4), t)
        self._write(topics["mask"], _IMAGE, self._image(t, mask, "mono8", 1), t)
        self._write(topics["overlay"], _IMAGE, self._image(t, overlay, "rgb8", 3), t)

    def score(self, t: float, score: float) -> None:
        msg = self.ts.types["std_msgs/msg/Float32"](data=float(score))
        self._write(self.cfg.topics.score, "std_msgs/msg/Float32", msg, t)

    def graphs(self, t: float, graphs: GraphView) -> None:
        tp = self.cfg.topics
        sup = self._path(t, graphs.supervision_poses, graphs.supervision_stamps)
        self._write(tp.supervision_path, "nav_msgs/msg/Path", sup, t)
        mis = self._path(t, graphs.mission_poses, graphs.mission_stamps)
        self._write(tp.mission_path, "nav_msgs/msg/Path", mis, t)
        markers = self._footprints(t, graphs.polygons, graphs.polygon_scores)
        self._write(tp.footprints, "visualization_msgs/msg/MarkerArray", markers, t)

    def _pose(self, T: NDArray[np.float64]) -> Any:
        p, q = pose_to_ros(T)
        types = self.ts.types
        return types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    def _path(self, t: float, poses: NDArray[np.float64], stamps: NDArray[np.float64]) -> Any:
        frame = self.cfg.topics.world_frame
        stamped = self.ts.types["geometry_msgs/msg/PoseStamped"]
        items = [
            stamped(header=self._header(float(s), frame), pose=self._pose(T))
            for T, s in zip(poses, stamps, strict=True)
        ]
        return self.ts.types["nav_msgs/msg/Path"](header=self._header(t, frame), poses=items)

    def _footprints(
        self, t: float, polygons: NDArray[np.float64], scores: NDArray[np.float64]
    ) -> Any:
        """One ``TRIANGLE_LIST`` marker (ns ``wvn_footprints``, id 0) as the node publishes."""
        types = self.ts.types
        marker_t: Any = types["visualization_msgs/msg/Marker"]
        points, colours = footprint_triangles(polygons, scores)
        point, rgba = types["geometry_msgs/msg/Point"], types["std_msgs/msg/ColorRGBA"]
        marker = marker_t(
            header=self._header(t, self.cfg.topics.world_frame), ns="wvn_footprints", id=0,
            type=marker_t.TRIANGLE_LIST,
            action=marker_t.ADD if len(polygons) else marker_t.DELETE,
            pose=self._pose(np.eye(4)),
            scale=types["geometry_msgs/msg/Vector3"](x=1.0, y=1.0, z=1.0),
            color=rgba(r=0.0, g=0.0, b=0.0, a=0.0),
            lifetime=types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            frame_locked=False,
            points=[point(x=float(x), y=float(y), z=float(z)) for x, y, z in points],
            colors=[rgba(r=float(r), g=float(g), b=float(b), a=float(a))
                    for r, g, b, a in colours],
            texture_resource="",
            texture=types["sensor_msgs/msg/CompressedImage"](
                header=self._header(0.0, ""), format="", data=np.zeros(0, np.uint8)
            ),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=types["visualization_msgs/msg/MeshFile"](
                filename="", data=np.zeros(0, np.uint8)
            ),
            mesh_use_embedded_materials=False,
        )  # fmt: skip
        return types["visualization_msgs/msg/MarkerArray"](markers=[marker])

    def local_map(self, t: float, m: MapView) -> None:
        types = self.ts.types
        occ = occupancy_values(m.traversability)
        info = types["nav_msgs/msg/MapMetaData"](
            map_load_time=self._header(t, "").stamp, resolution=float(m.resolution),
            width=int(occ.shape[0]), height=int(occ.shape[1]),
            origin=self._pose(_translation(m.origin_xy, m.z)),
        )  # fmt: skip
        grid = types["nav_msgs/msg/OccupancyGrid"](
            header=self._header(t, self.cfg.topics.world_frame), info=info,
            data=np.ascontiguousarray(occ.T).reshape(-1),  # row = y, x fastest
        )  # fmt: skip
        self._write(self.cfg.topics.local_map, "nav_msgs/msg/OccupancyGrid", grid, t)

    def close(self) -> None:
        """Finish the bag (index and ``metadata.yaml``). Idempotent."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.close()
            except (WriterError, OSError) as exc:
                raise LogError(f"cannot finish the MCAP output {self.path}: {exc}") from exc


def _translation(xy: NDArray[np.float64], z: float) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:2, 3] = xy
    T[2, 3] = z
    return T
