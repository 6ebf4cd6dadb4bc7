"""Rehearse a world's demonstration: the operator drives it in the physics alone (no camera, no
learning, a few seconds of wall time), to see *what* it would show the robot before spending a
``wvn demo`` on it: which glances it reaches and when, and how long the robot stands on each
class of ground (``0 s`` in water: the lake was never shown).

::

    python -m wvn.sim.rehearsal --world grass-lake --seeds 0 1 2 [--set demo.glance_reach=null]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

from wvn.config import WVNConfig, load_config
from wvn.sim.demo import demo_config, demonstration_operator, landmarks_of
from wvn.sim.diagnostics import CLASS_NAMES
from wvn.sim.operator import demonstrate
from wvn.sim.simulator import Simulator
from wvn.sim.worlds import build_world

__all__ = ["GlanceVisit", "Rehearsal", "main", "rehearse"]


@dataclass
class GlanceVisit:
    """One planned glance: the kind of ground it shows, its target ``(x, y)``, m, and when the
    operator began turning toward it (``None``: never, the demonstration ended first)."""

    kind: str
    target: tuple[float, float]
    started: float | None = None


@dataclass
class Rehearsal:
    """What one demonstration would show: its glances, the seconds the robot's base stood on each
    ground class (:data:`~wvn.sim.diagnostics.CLASS_NAMES`), and the distance it drove, m."""

    world: str
    seed: int
    glances: list[GlanceVisit]
    seconds_on: dict[str, float] = field(default_factory=dict)
    distance: float = 0.0


def rehearse(cfg: WVNConfig, world: str, seed: int) -> Rehearsal:
    """Drive ``cfg``'s demonstration of ``world`` ``seed`` for ``sim.demo_duration`` simulated
    seconds without rendering, as ``wvn demo`` would drive it (the same operator and physics)."""
    cfg = demo_config(cfg, world, seed)
    w = build_world(world, seed, cfg.sim)
    op = demonstration_operator(w, cfg)
    kinds = {(x, y): kind for kind, x, y, _ in landmarks_of(w, set(cfg.demo.glance_kinds))}
    visits = [GlanceVisit(kinds.get(g.target, "?"), g.target) for g in op.glances]
    seconds = dict.fromkeys(CLASS_NAMES.values(), 0.0)
    dt = 1.0 / cfg.sim.control_rate
    with Simulator(w, cfg) as sim:
        for s in demonstrate(sim, op, render=False):
            for v in visits[: op.glances_begun]:
                if v.started is None:
                    v.started = round(s.t, 2)
            xy = sim.pose()[:2, 3]  # the true pose, as the demo's ground log
            name = CLASS_NAMES.get(int(w.class_at(xy[0], xy[1])))
            if name is not None:
                seconds[name] += dt
    return Rehearsal(
        world=world,
        seed=seed,
        glances=visits,
        seconds_on={k: round(v, 2) for k, v in seconds.items() if v > 0},
        distance=round(op.progress, 2),
    )


def main(argv: Sequence[str] | None = None) -> None:
    """Print one JSON line per world seed (see :class:`Rehearsal`)."""
    from wvn.cli import parse_overrides

    p = argparse.ArgumentParser(prog="python -m wvn.sim.rehearsal", description=__doc__)
    p.add_argument("--world", required=True, choices=["hilly", "forest", "grass-lake", "flat"])
    p.add_argument("--seeds", type=int, nargs="+", required=True)
    p.add_argument("--config", default=None, help="YAML configuration file")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = p.parse_args(argv)
    cfg = load_config(args.config, parse_overrides(args.set))
    for seed in args.seeds:
        print(json.dumps(asdict(rehearse(cfg, args.world, seed))), flush=True)


if __name__ == "__main__":
    main()
