"""A short soak in CI: ``benchmarks/soak.py``'s mission, 90 simulated seconds, in-process.

The robot walks the soak world's circle at 1 m/s with the learner on (2 steps per image) and the
mission persisted every 5 s, 2 % of the proprioceptive samples (NaN twists) and of the images
(truncated) bad. The mission graph's cap is 30 nodes, reached after ~12 simulated seconds, so
the second half of the run (45 to 90 s) shows whether memory stays flat at the cap. Memory is
measured in ways that do not depend on the machine or its load: the mission graph's node count
and byte count, and the Python allocations that ``tracemalloc`` sees (numpy arrays included;
torch's own allocator and SQLite's are not traced). Process RSS, which glibc's heap and the
machine make noisy, is left to the benchmark (docs/RELIABILITY.md, "Soak run").
"""

from __future__ import annotations

import gc
import importlib.util
import sys
import tracemalloc
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

pytestmark = [pytest.mark.faults, pytest.mark.slow]

CAP = 30
SIM_S = 90.0
HALF_S = SIM_S / 2
SAMPLE_EVERY = 5.0
FAULT_RATE = 0.02
STEPS_PER_IMAGE = 2
TRACE_FROM_S = 30.0
"""Simulated time ``tracemalloc`` starts at: after the cap is reached, and early enough that by
half time every node in the graph was made under tracing (checked), so that untraced nodes being
replaced by traced ones does not count as growth. Tracing slows the loop 2-3x, hence not from 0."""
TRACED_GROWTH_BOUND = 128 * 1024
"""Bytes the traced Python allocations (after a garbage collection) may grow over the second
half. Measured: up to ~60 kB (the loss history filling towards ``learning.max_history``, 32 B a
step; small torch and dictionary objects). The same run without the cap grows ~220 kB (the
nodes' features are torch tensors, which tracemalloc does not see: the node count and the
graph's bytes catch that first); a leak of 500 B per image would add ~110 kB."""


def _load_soak() -> ModuleType:
    """``benchmarks/soak.py`` as a module (``benchmarks`` is not a package)."""
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "soak.py"
    spec = importlib.util.spec_from_file_location("soak", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["soak"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


soak = _load_soak()


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The short soak; with, at each sample, the learning steps and (from ``TRACE_FROM_S``) the
    traced memory; the oldest node's time at half time; every warning raised during the run."""
    settings = soak.SoakSettings(
        minutes=30.0,  # a safety net only: the run ends after SIM_S simulated seconds
        sim_minutes=SIM_S / 60.0,
        max_nodes=CAP,
        sample_every=SAMPLE_EVERY,
        steps_per_image=STEPS_PER_IMAGE,
        fault_rate=FAULT_RATE,
    )
    traced: dict[float, int] = {}
    steps: dict[float, int] = {}
    oldest: dict[float, float] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mission = soak.Soak(settings, tmp_path_factory.mktemp("soak"))

        def on_sample(w: Any) -> None:
            if w.sim_s == TRACE_FROM_S:
                tracemalloc.start()
            if tracemalloc.is_tracing():
                gc.collect()
                traced[w.sim_s] = tracemalloc.get_traced_memory()[0]
            steps[w.sim_s] = mission.pipe.learner.steps
            if w.sim_s == HALF_S:
                oldest[w.sim_s] = min(n.t for n in mission.pipe.mission_graph.nodes())

        try:
            mission.run(on_sample)
        finally:
            tracemalloc.stop()
            mission.pipe.close()
            mission.pipe.store.close()
    return {"soak": mission, "traced": traced, "steps": steps, "oldest": oldest,
            "warnings": list(caught)}  # fmt: skip


def test_soak_ran_to_the_end_with_no_error_and_no_warning(run: dict[str, Any]) -> None:
    windows = run["soak"].windows
    assert [w.sim_s for w in windows] == [SAMPLE_EVERY * (k + 1) for k in range(18)]
    assert [str(w.message) for w in run["warnings"]] == []


def test_soak_graph_never_exceeds_its_cap_and_reaches_it_early(run: dict[str, Any]) -> None:
    mission = run["soak"]
    assert mission.peak_nodes == CAP  # the most nodes after any image
    reached = next(w.sim_s for w in mission.windows if w.nodes == CAP)
    assert reached <= SIM_S / 4
    assert all(w.nodes == CAP for w in mission.windows if w.sim_s >= reached)


def test_soak_every_bad_input_is_refused_and_counted(run: dict[str, Any]) -> None:
    mission = run["soak"]
    injected = mission.injected
    assert injected["NaN twist"] >= 20 and injected["truncated image"] >= 5
    # each refusal is a bad input's, named by its error; no good input was refused
    assert mission.drops == {
        "v_measured contains NaN or infinite values": injected["NaN twist"],
        "image is 64x24 but camera info says 64x48": injected["truncated image"],
    }
    assert sum(w.drops for w in mission.windows) == sum(injected.values())


def test_soak_predicts_every_good_image_and_keeps_learning(run: dict[str, Any]) -> None:
    mission, steps = run["soak"], run["steps"]
    images = int(SIM_S * soak.RATE / soak.IMAGE_EVERY)
    assert sum(w.images for w in mission.windows) == images - mission.injected["truncated image"]
    # every image of the second half was followed by its learning steps
    second = sum(w.images for w in mission.windows if w.sim_s > HALF_S)
    assert steps[SIM_S] - steps[HALF_S] == STEPS_PER_IMAGE * second
    assert all(w.images >= 20 for w in mission.windows)  # of 25 images per window


def test_soak_memory_is_flat_once_the_cap_is_reached(run: dict[str, Any]) -> None:
    mission, traced = run["soak"], run["traced"]
    half = [w for w in mission.windows if w.sim_s >= HALF_S]
    graph_bytes = [1e6 * w.graph_mb for w in half]
    # the graph's own bytes vary with the unfrozen nodes' relabelling state, not with time
    assert max(graph_bytes) <= 1.2 * min(graph_bytes), graph_bytes
    # every node at half time was made under tracing: the baseline holds the whole graph
    assert run["oldest"][HALF_S] > TRACE_FROM_S
    growth = {t: m - traced[HALF_S] for t, m in traced.items() if t >= HALF_S}
    assert max(growth.values()) <= TRACED_GROWTH_BOUND, growth
