"""Record a simulated run as a ROS 2 bag (MCAP) with the standard messages wvn replays.

Topics are those of :class:`wvn.config.TopicsConfig`: ``sensor_msgs/Image`` (rgb8, or
``CompressedImage``) and ``sensor_msgs/CameraInfo`` per frame, ``nav_msgs/Odometry`` and
``geometry_msgs/TwistStamped`` (the command) per control tick, the ground-truth traversability
image (mono8: 255 traversable, 0 untraversable, 128 unknown) per frame, and the camera extrinsic
once on ``/tf_static``. ``wvn run`` replays such a bag like a real robot's log.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType

import numpy as np
from numpy.typing import NDArray

from wvn.config import WVNConfig
from wvn.geometry import CameraInfo
from wvn.io.bag import BagWriter
from wvn.sim.operator import DemonstrationOperator, SimSample, demonstrate
from wvn.sim.simulator import Simulator
from wvn.sim.terrain import GT_TRAVERSABLE, GT_UNTRAVERSABLE
from wvn.sim.worlds import World

__all__ = ["SimRecorder", "gt_to_mono8", "record_demonstration"]


def gt_to_mono8(gt: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Ground truth ``(H, W)`` (1 / 0 / 255 unknown) as the log's mono8 mask (255 / 0 / 128)."""
    out = np.full(gt.shape, 128, dtype=np.uint8)
    out[gt == GT_TRAVERSABLE] = 255
    out[gt == GT_UNTRAVERSABLE] = 0
    return out


class SimRecorder:
    """Writes :class:`SimSample` records to a new bag. Use as a context manager.

    Args:
        path: bag directory to create (must not exist).
        cfg: configuration; ``cfg.topics`` names the topics and frames.
        camera: the camera of the frames; its extrinsic goes to ``/tf_static`` on opening.
        compressed: write JPEG ``CompressedImage`` instead of raw ``Image``.

    Raises:
        LogError: ``path`` exists or cannot be created.
    """

    def __init__(
        self, path: str | Path, cfg: WVNConfig, camera: CameraInfo, compressed: bool = False
    ) -> None:
        self.cfg = cfg
        self.camera = camera
        self.compressed = compressed
        self._bag = BagWriter(path, cfg.topics)
        self._static_written = False

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return dict(self._bag.counts)

    def write(self, sample: SimSample) -> None:
        """Write one control tick: odometry and command, and on camera ticks camera info, image and
        ground truth (the static camera transform precedes the first message)."""
        bag, t = self._bag, sample.t
        if not self._static_written:
            bag.write_static_transform(
                t, self.cfg.topics.base_frame, self.cfg.topics.camera_frame, self.camera.T_base_cam
            )
            self._static_written = True
        bag.write_odometry(t, sample.T_world_base, sample.twist)
        vx, vy, wz = sample.command
        bag.write_command(t, np.array([vx, vy, 0.0, 0.0, 0.0, wz]))
        if sample.frame is not None:
            f = sample.frame
            # camera info first: a reader at the same stamp then has it when the image comes
            bag.write_camera_info(t, f.camera.K, f.camera.height, f.camera.width)
            bag.write_image(t, f.rgb, compressed=self.compressed)
            bag.write_ground_truth(t, gt_to_mono8(f.gt))

    def close(self) -> None:
        """Finish the bag. Idempotent."""
        self._bag.close()

    def __enter__(self) -> SimRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def record_demonstration(
    path: str | Path,
    world: World,
    cfg: WVNConfig | None = None,
    duration: float | None = None,
    compressed: bool = False,
    progress: bool = False,
) -> dict[str, int]:
    """Drive ``world``'s demonstration route for ``duration`` s (default ``cfg.sim.demo_duration``)
    from its start and record it to a new bag at ``path``; returns the message count per topic.

    With ``progress``, a bar on stderr counts simulated seconds (with the frames written)."""
    from tqdm import tqdm

    cfg = cfg or WVNConfig()
    duration = cfg.sim.demo_duration if duration is None else duration
    sim = Simulator(world, cfg)
    bar = tqdm(
        total=duration,
        disable=not progress,
        desc="wvn record",
        bar_format=_BAR,
        dynamic_ncols=True,
    )
    try:
        with SimRecorder(path, cfg, sim.camera, compressed=compressed) as rec:
            for sample in demonstrate(
                sim, DemonstrationOperator.for_world(world, cfg.sim), duration
            ):
                rec.write(sample)
                bar.update(min(1.0 / cfg.sim.control_rate, duration - bar.n))
                if sample.frame is not None:
                    bar.set_postfix_str(f"frames={rec.counts.get(cfg.topics.image, 0)}")
            return rec.counts
    finally:
        bar.close()
        sim.close()


_BAR = (
    "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} simulated s "
    "[{elapsed}<{remaining}{postfix}]"
)
"""Progress bar layout of :func:`record_demonstration`: simulated seconds, not ticks."""
