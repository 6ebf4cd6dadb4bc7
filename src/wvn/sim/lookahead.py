"""Run a demonstration one camera frame ahead of the learner.

The demonstration's operator steers from the simulator's state alone, never from what the pipeline
learns, so the simulation can run ahead of its consumer: :func:`look_ahead` pulls control ticks
from :func:`wvn.sim.operator.demonstrate` until the *next* camera frame is rendered, hands that
frame's feature extraction (:meth:`WVNPipeline.extract`) to a worker thread, and only then yields
the ticks before it. While the caller feeds frame ``k`` and trains on it, frame ``k + 1``'s
backbone and segmentation run beside it (torch and OpenCV release the GIL).

The caller sees the same ticks in the same order, each with what it would have read from the
simulator at that tick (the class of the ground under the robot's true position), so every result
is the same as without the look-ahead; only the wall time changes.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from wvn.features.extractor import ExtractedFeatures
from wvn.sim.operator import SimSample
from wvn.sim.simulator import Simulator

__all__ = ["Tick", "look_ahead"]

Extract = Callable[[NDArray[np.uint8]], ExtractedFeatures]


@dataclass(frozen=True)
class Tick:
    """One control tick of the demonstration as its consumer should see it.

    Attributes:
        sample: the tick (odometry, twist, command, the camera frame on camera ticks).
        ground_class: terrain class under the robot's true position at this tick.
        features: the frame's features, being extracted in the worker (``None`` without a frame
            or without an extractor); ``result()`` waits for them and re-raises a failure.
    """

    sample: SimSample
    ground_class: int
    features: Future[ExtractedFeatures] | None = None


def _ground_class(sim: Simulator) -> int:
    xy = sim.pose()[:2, 3]
    return int(sim.world.class_at(xy[0], xy[1]))


def look_ahead(
    samples: Iterator[SimSample], sim: Simulator, extract: Extract | None
) -> Iterator[Tick]:
    """The ticks of ``samples`` (a :func:`demonstrate` run in ``sim``), each yielded once the next
    camera frame after it is rendered and its ``extract`` submitted to a worker thread.

    ``extract=None``: no worker, no look-ahead; each tick is yielded as it comes. Closing the
    iterator early stops the worker after its current extraction.
    """
    if extract is None:
        for sample in samples:
            yield Tick(sample, _ground_class(sim))
        return
    pool = ThreadPoolExecutor(1, thread_name_prefix="wvn-lookahead")
    pending: deque[Tick] = deque()
    try:
        for sample in samples:  # ``sim`` stays at this tick until the next pull
            future = None if sample.frame is None else pool.submit(extract, sample.frame.rgb)
            tick = Tick(sample, _ground_class(sim), future)
            if future is not None:
                while pending:  # everything before this frame can go now
                    yield pending.popleft()
            pending.append(tick)
        while pending:
            yield pending.popleft()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
