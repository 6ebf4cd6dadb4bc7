"""The demonstration run one camera frame ahead gives its consumer the same ticks."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

from wvn.config import load_config_dict
from wvn.features.extractor import ExtractedFeatures
from wvn.pipeline import WVNPipeline
from wvn.sim import DemonstrationOperator, Simulator, build_world, demonstrate
from wvn.sim.lookahead import look_ahead

pytestmark = pytest.mark.sim

CFG = {
    "sim": {"texture_size": 128, "image_height": 32, "image_width": 32, "n_held_out": 0},
    "backbone": {"name": "classical", "input_size": [32, 32]},
    "segmentation": {"n_segments": 20},
}


def run(ahead: bool) -> tuple[list[tuple], list[float], list[int], list[ExtractedFeatures]]:
    """Consume 4 simulated seconds of hilly 0: per tick (t, x, y, ground class, has frame), the
    simulator's time when each frame was consumed, the extractions and the frames' features."""
    cfg = load_config_dict(CFG)
    sim = Simulator(build_world("hilly", 0, cfg.sim), cfg)
    op = DemonstrationOperator.for_world(sim.world, cfg.sim)
    pipe = WVNPipeline(cfg)
    calls: list[int] = []

    def extract(rgb: np.ndarray) -> ExtractedFeatures:
        calls.append(1)
        return pipe.extract(rgb)

    ticks, seen, feats = [], [], []
    samples = demonstrate(sim, op, duration=4.0, control_rate=10.0, camera_rate=2.0)
    for tick in look_ahead(samples, sim, extract if ahead else None):
        s = tick.sample
        ticks.append((s.t, *s.T_world_base[:2, 3], tick.ground_class, s.frame is not None))
        if s.frame is not None:
            seen.append(sim.time)
            if tick.features is not None:
                feats.append(tick.features.result())
            else:
                feats.append(pipe.extract(s.frame.rgb))
    return ticks, seen, calls, feats


def test_look_ahead_yields_the_same_ticks_with_the_next_frame_submitted() -> None:
    plain, _, no_calls, plain_feats = run(ahead=False)
    ahead, seen, calls, ahead_feats = run(ahead=True)
    assert ahead == plain and len(plain) == 40
    assert not no_calls and len(calls) == len(plain_feats) == 8
    # frame k is consumed with the simulator at frame k + 1, rendered and submitted (the last
    # has none after it: the run has ended then, stepped past its last tick)
    frame_times = [t[0] for t in plain if t[4]]
    assert seen == pytest.approx([*frame_times[1:], 4.0])
    for p, a in zip(plain_feats, ahead_feats, strict=True):
        np.testing.assert_array_equal(p.segments.numpy(), a.segments.numpy())
        np.testing.assert_array_equal(p.features.numpy(), a.features.numpy())


def test_closing_early_stops_the_worker() -> None:
    cfg = load_config_dict(CFG)
    sim = Simulator(build_world("hilly", 0, cfg.sim), cfg)
    op = DemonstrationOperator.for_world(sim.world, cfg.sim)
    pipe = WVNPipeline(cfg)
    it = look_ahead(demonstrate(sim, op, duration=4.0), sim, pipe.extract)
    first = next(it)
    assert first.features is not None and first.sample.frame is not None
    it.close()  # shuts the worker down; the submitted extraction finished or was cancelled
    assert first.features.done()
