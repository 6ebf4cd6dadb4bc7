"""``wvn demo`` end to end on a short run, and its scoring helpers on tiny hand-made inputs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

from wvn.cli import main
from wvn.config import WVNConfig, load_config_dict
from wvn.errors import ConfigError, InputError
from wvn.eval.metrics import best_threshold_accuracy
from wvn.eval.visualize import figure_to_rgb
from wvn.sim import TerrainClass, build_world
from wvn.sim.demo import (
    EvalPoint,
    _spur,
    demo_config,
    demonstration_glances,
    demonstration_operator,
    demonstration_route,
    horizon_accuracy,
    landmarks_of,
    learning_curve_figure,
    plot_learning_curve,
    run_demo,
    score_views,
)
from wvn.sim.diagnostics import CLASS_NAMES, per_class_scores
from wvn.sim.layout import generate_layout
from wvn.sim.worlds import World

pytestmark = pytest.mark.sim

KEYS = {
    "pixel_accuracy",
    "auroc",
    "auroc_lower_half",
    "horizon_baseline_accuracy",
    "learning_steps",
    "demo_seconds",
    "threshold",
    "world",
    "seed",
}


def small(**extra: dict) -> dict:
    """A demo small enough for a test: 10 simulated seconds, 96x96 frames, 128x128 input."""
    data: dict = {
        "sim": {
            "demo_duration": 10.0,
            "image_height": 96,
            "image_width": 96,
            "texture_size": 512,
            "n_held_out": 6,
        },
        "demo": {
            "input_size": [128, 128],
            "steps_per_frame": 8,
            "eval_every": 10,
            "n_overlays": 2,
            "overlay_views": 2,
            # the 10 s route would spend its seconds detouring into hilly 0's first mud patch
            # (mud entry is covered by test_mud_entry_* and by the 2-minute demo)
            "mud_entry": None,
        },
        "segmentation": {"n_segments": 60},
    }
    for k, v in extra.items():
        data.setdefault(k, {}).update(v)
    return data


def test_short_demo_learns_and_writes_its_outputs(tmp_path: Path) -> None:
    m = run_demo(load_config_dict(small()), world="hilly", seed=0, out_dir=tmp_path, progress=False)
    assert set(m) >= KEYS
    assert m["world"] == "hilly" and m["seed"] == 0 and m["demo_seconds"] == 10.0
    assert m["frames"] == 20 and m["held_out_views"] == 6
    # sync learning: 8 steps after every frame that has a supervised mission node to sample
    assert 8 * 15 <= m["learning_steps"] <= 8 * 20
    assert m["supervised_mission_nodes"] >= 15
    assert 0.0 < m["threshold"] < 1.0
    # far better than chance after 10 s (the 2-minute run is the demo's real test)
    assert m["auroc"] > 0.7 and m["pixel_accuracy"] > 0.7
    assert 0.5 < m["horizon_baseline_accuracy"] < 1.0
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["pixel_accuracy"] == pytest.approx(m["pixel_accuracy"])
    curve = json.loads((tmp_path / "curve.json").read_text())
    steps = [e["step"] for e in curve["evaluations"]]
    assert steps[0] == 0 and steps[-1] == m["learning_steps"] and steps == sorted(steps)
    assert len(curve["losses"]["total"]) == m["learning_steps"]
    # the model improves on the held-out views over its untrained self
    assert curve["evaluations"][-1]["auroc"] > curve["evaluations"][0]["auroc"] + 0.1
    pngs = ["learning_curve.png", "world_map.png", *m["overlays"]]
    assert len(m["overlays"]) == 2 and m["distance_driven_m"] > 5.0
    for name in pngs:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "checkpoint.pt").is_file()
    check_per_class(m)


def check_per_class(m: dict) -> None:
    """``per_class`` and the other diagnosis keys are present and consistent."""
    per_class = m["per_class"]
    assert set(per_class) <= set(CLASS_NAMES.values()) and {"path", "sky"} <= set(per_class)
    assert sum(c["fraction"] for c in per_class.values()) == pytest.approx(1.0)
    for name, c in per_class.items():
        assert 0.0 < c["fraction"] <= 1.0
        assert 0.0 <= c["traversable_rate"] <= 1.0 and 0.0 <= c["mean_traversability"] <= 1.0
        assert 0.0 <= c["traversable_rate_best_threshold"] <= 1.0
        assert 0.0 <= c["mean_confidence"] <= 1.0
        assert (c["accuracy"] is None) == (name == "sky")
        if name in ("path", "short_grass", "tall_grass"):  # traversable in the ground truth
            assert c["accuracy"] == pytest.approx(c["traversable_rate"])
        elif name != "sky":
            assert c["accuracy"] == pytest.approx(1.0 - c["traversable_rate"])
    known = {k: c for k, c in per_class.items() if k != "sky"}
    weight = sum(c["fraction"] for c in known.values())
    pooled = sum(c["fraction"] * c["accuracy"] for c in known.values()) / weight
    assert pooled == pytest.approx(m["pixel_accuracy"])
    assert m["pixel_accuracy_best_threshold"] >= m["pixel_accuracy"] - 1e-9
    assert 0.0 <= m["best_threshold"] <= 1.0 + 1e-6
    ground = m["score_by_ground_class"]
    assert sum(g["seconds"] for g in ground.values()) == pytest.approx(m["demo_seconds"])
    assert all(0.0 <= g["min_score"] <= g["mean_score"] <= 1.0 for g in ground.values())
    sup = m["supervision_by_class"]
    assert sum(c["pixels"] for c in sup.values()) == pytest.approx(1.0)
    assert sum(c["labelled_pixels"] for c in sup.values()) == pytest.approx(1.0)
    assert sup["path"]["labelled_share"] > 0.0


@pytest.mark.parametrize("world_name", ["hilly", "forest", "grass-lake"])
def test_every_demonstration_steps_into_mud(world_name: str) -> None:
    """The two route-side mud patches lie in a clearing away from the start, so the operator's
    route can lead the robot into one in every world (where the robot learns mud by being
    slowed), and stays out of the rest of the mud."""
    for seed in (0, 1, 2):
        cfg = demo_config(load_config_dict({}), world_name, seed)  # the demo's own world
        sc = cfg.sim
        layout = generate_layout(world_name, seed, sc.world_size, sc.texture_size, sc.n_held_out)
        world = World(layout=layout, mjcf="", assets={}, geom_classes={})  # no MuJoCo model
        route = demonstration_route(world, cfg.demo)
        in_mud = 0.1 * (world.class_at(route[:, 0], route[:, 1]) == TerrainClass.MUD).sum()
        assert 0.5 < in_mud < 10.0, (world_name, seed, in_mud)


def _layout_world(world_name: str, seed: int) -> tuple[World, WVNConfig]:
    cfg = demo_config(load_config_dict({}), world_name, seed)
    sc = cfg.sim
    layout = generate_layout(world_name, seed, sc.world_size, sc.texture_size, sc.n_held_out)
    return World(layout=layout, mjcf="", assets={}, geom_classes={}), cfg


def test_glances_walk_up_to_the_lake_and_back() -> None:
    """The route passes the lake side-on, several metres off, so the operator walks a straight
    spur up to its shore, holds the camera on it and walks back; never onto mud or water, never
    near a tree; worlds without a lake, or no glance kinds, get none."""
    for seed in (0, 1, 2):
        world, cfg = _layout_world("grass-lake", seed)
        assert cfg.demo.glance_entry is not None  # the default wades in: first the dry spur
        assert cfg.demo.glance_kinds == ("water", "mud")  # the lake first; here the lake alone
        dc = dataclasses.replace(cfg.demo, glance_entry=None, glance_kinds=("water",))
        route = demonstration_route(world, dc)
        spurred, glances = demonstration_glances(world, route, dc)
        lx, ly, lr = world.layout.lake
        assert len(glances) == dc.glances_per_landmark == 1, seed
        g = glances[0]
        assert g.target == pytest.approx((lx, ly)) and g.hold == dc.glance_hold
        assert g.wade_to is None
        tip = spurred[g.index]
        k = (len(spurred) - len(route) + 1) // 2  # points out, the tip included (k - 1 back)
        base = g.index - k  # the route point the spur leaves from and returns to
        np.testing.assert_array_equal(spurred[: base + 1], route[: base + 1])
        np.testing.assert_array_equal(spurred[base + 2 * k :], route[base + 1 :])
        out, back = spurred[base + 1 : g.index], spurred[g.index + 1 : base + 2 * k]
        np.testing.assert_array_equal(out, back[::-1])  # back along the same line
        assert 0.0 < np.hypot(*(tip - spurred[base])) <= dc.glance_range
        cls = world.class_at(spurred[:, 0], spurred[:, 1])
        assert not np.isin(cls, [TerrainClass.WATER]).any()
        d = np.linspace(0.0, 1.0, 400)[:, None] * (np.array([lx, ly]) - tip) + tip
        wet = np.flatnonzero(world.class_at(d[:, 0], d[:, 1]) == TerrainClass.WATER)
        shore = np.hypot(*(d[wet[0]] - tip))
        assert dc.glance_clearance <= shore < dc.glance_clearance + 0.5  # close, not in
        assert np.hypot(*(tip - (lx, ly))) < lr + dc.glance_clearance + 0.5
        wade = dataclasses.replace(dc, glance_entry=0.5)
        waded, (g2,) = demonstration_glances(world, route, wade)
        np.testing.assert_array_equal(waded[g2.index], tip)  # holds at the same point, dry
        assert g2.wade_to is not None
        mirror = 2 * g2.wade_to - g2.index  # the hold point on the way back
        np.testing.assert_array_equal(waded[mirror], waded[g2.index])
        far = waded[np.argmin(np.hypot(waded[:, 0] - lx, waded[:, 1] - ly))]  # wading in
        assert int(world.class_at(far[0], far[1])) == TerrainClass.WATER
        past = np.hypot(*(far - tip)) - dc.glance_clearance  # past the shore
        assert 0.3 < past <= 0.5 + 0.11  # within a route spacing
        none = dataclasses.replace(dc, glance_kinds=())
        same, nothing = demonstration_glances(world, route, none)
        assert nothing == [] and np.array_equal(same, route)
    world, cfg = _layout_world("hilly", 0)  # no lake: glances at mud patches only
    route = demonstration_route(world, cfg.demo)
    lake_only = dataclasses.replace(cfg.demo, glance_kinds=("water",))
    assert demonstration_glances(world, route, lake_only)[1] == []
    spurred, glances = demonstration_glances(world, route, cfg.demo)
    assert 1 <= len(glances) <= 3
    for g in glances:
        assert g.wade_to is not None
        end = spurred[g.wade_to]
        assert int(world.class_at(end[0], end[1])) == TerrainClass.MUD  # waded into mud
        assert int(world.class_at(*g.target)) == TerrainClass.MUD  # facing a patch's middle
    with pytest.raises(ConfigError, match=r"demo\.glance_kinds must be among"):
        load_config_dict({"demo": {"glance_kinds": ["lava"]}})
    with pytest.raises(ConfigError, match=r"demo\.glance_hold must be > 0"):
        load_config_dict({"demo": {"glance_hold": 0}})
    with pytest.raises(ConfigError, match=r"demo\.glance_entry must lie in \(0, 3\) m"):
        load_config_dict({"demo": {"glance_entry": -1}})


def _spur_base(spurred: np.ndarray, route: np.ndarray, index: int) -> int:
    """The route point the only spur of ``spurred`` leaves from (its hold at ``index``)."""
    k = (len(spurred) - len(route) + 1) // 2
    return index - k


@pytest.mark.parametrize("glance_range", [6.0, 8.0])
def test_a_first_glance_leaves_the_route_where_the_lake_first_comes_in_reach(
    glance_range: float,
) -> None:
    earlier = 0
    for seed in (0, 1, 2):
        world, cfg = _layout_world("grass-lake", seed)
        nearest = dataclasses.replace(
            cfg.demo, glance_kinds=("water",), glance_entry=None, glance_range=glance_range
        )
        first = dataclasses.replace(nearest, glance_start="first")
        route = demonstration_route(world, nearest)
        lx, ly, _ = world.layout.lake
        bases = []
        for dc in (nearest, first):
            spurred, (g,) = demonstration_glances(world, route, dc)
            assert g.target == pytest.approx((lx, ly))
            bases.append(_spur_base(spurred, route, g.index))
        assert bases[1] <= bases[0], seed
        earlier += bases[1] < bases[0]
        spacing = float(np.mean(np.linalg.norm(np.diff(route, axis=0), axis=1)))
        ((_, x, y, r),) = landmarks_of(world, {"water"})
        for i in range(bases[1]):  # no route point before it has a spur to the lake
            gap = np.hypot(route[i, 0] - x, route[i, 1] - y) - r
            assert gap > glance_range or _spur(world, route[i], (x, y), first, spacing) is None
    assert earlier >= 1  # on some seed the lake is shown before its nearest point is reached
    with pytest.raises(ConfigError, match=r"demo\.glance_start"):
        load_config_dict({"demo": {"glance_start": "last"}})


def test_glances_leave_the_route_only_within_the_reach_of_the_demonstration() -> None:
    """With a reach, a spur leaves from the nearest route point within that distance along the
    route that has a valid spur, and none where no such point has; the operator built from the
    config takes ``glance_reach`` of the distance the demonstration drives at full speed."""
    moved = 0
    for seed in (0, 1, 2):
        world, cfg = _layout_world("grass-lake", seed)
        dc = dataclasses.replace(cfg.demo, glance_kinds=("water",), glance_entry=None)
        route = demonstration_route(world, dc)
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))]
        spacing = float(np.mean(np.diff(arc)))
        spurred, (g,) = demonstration_glances(world, route, dc)
        free = _spur_base(spurred, route, g.index)
        lx, ly, lr = world.layout.lake
        gap = np.hypot(route[:, 0] - lx, route[:, 1] - ly) - lr
        reach = 0.5 * float(arc[free])  # the unconstrained spur lies beyond it
        valid = [
            i
            for i in np.flatnonzero((arc <= reach) & (gap <= dc.glance_range))
            if _spur(world, route[i], (lx, ly), dc, spacing) is not None
        ]
        spurred, glances = demonstration_glances(world, route, dc, reach=reach)
        if valid:
            base = _spur_base(spurred, route, glances[0].index)
            assert arc[base] <= reach < arc[free]
            assert base == min(valid, key=lambda i: gap[i])  # the nearest valid one in reach
            moved += 1
        else:
            assert glances == [] and np.array_equal(spurred, route)
        assert demonstration_glances(world, route, dc, reach=0.0)[1] == []
    assert moved >= 1
    world, cfg = _layout_world("grass-lake", 1)
    part = dataclasses.replace(cfg, demo=dataclasses.replace(cfg.demo, glance_reach=0.4))
    reach = 0.4 * part.sim.demo_speed * part.sim.demo_duration
    route = demonstration_route(world, part.demo)
    spurred, glances = demonstration_glances(world, route, part.demo, reach=reach)
    op = demonstration_operator(world, part)
    assert op.glances == glances and np.array_equal(op.route, spurred)
    anywhere = dataclasses.replace(cfg, demo=dataclasses.replace(cfg.demo, glance_reach=None))
    assert op.glances != demonstration_operator(world, anywhere).glances  # it constrains here
    with pytest.raises(ConfigError, match=r"demo\.glance_reach must lie in \(0, 1\]"):
        load_config_dict({"demo": {"glance_reach": 1.5}})


def test_mud_entry_steps_the_route_into_mud_or_up_to_it() -> None:
    cfg = demo_config(load_config_dict(small()), "hilly", 0)
    world = build_world("hilly", 0, cfg.sim)
    g = np.linspace(-world.size / 2, world.size / 2, 300)
    gx, gy = (a.ravel() for a in np.meshgrid(g, g))
    mud = world.class_at(gx, gy) == TerrainClass.MUD
    closest = {}
    for entry in (None, -0.6, 0.5):
        route = demonstration_route(world, dataclasses.replace(cfg.demo, mud_entry=entry))
        cls = world.class_at(route[:, 0], route[:, 1])
        assert not (cls == TerrainClass.WATER).any()
        in_mud = 0.1 * (cls == TerrainClass.MUD).sum()
        if entry is not None and entry > 0:  # steps in, never across a patch
            assert 0.5 < in_mud < 8.0
        else:
            assert in_mud == 0
        d = np.hypot(route[:, None, 0] - gx[mud][None], route[:, None, 1] - gy[mud][None])
        closest[entry] = float(d.min())
    assert closest[-0.6] < closest[None] and closest[-0.6] > 0.3
    with pytest.raises(ConfigError, match=r"demo\.mud_entry must lie in \(-5, 5\) m"):
        load_config_dict({"demo": {"mud_entry": 7}})


def test_best_threshold_accuracy_is_the_best_cut() -> None:
    s = np.array([0.9, 0.8, 0.8, 0.4, 0.3, 0.1])
    y = np.array([1, 1, 0, 1, 0, 0], bool)
    acc, thr = best_threshold_accuracy(s, y)
    # >= 0.4: 4 predicted traversable, 1 wrong (the 0.8 negative); 5 / 6 right
    assert acc == pytest.approx(5 / 6) and thr == pytest.approx(0.4)
    assert best_threshold_accuracy(s, np.zeros(6, bool))[0] == pytest.approx(1.0)
    assert best_threshold_accuracy(s, np.ones(6, bool)) == (pytest.approx(1.0), 0.1)
    assert np.isnan(best_threshold_accuracy(np.zeros(0), np.zeros(0, bool))[0])


def test_per_class_scores_count_each_class() -> None:
    cls = np.array([[8, 8], [0, 7], [0, 2]], dtype=np.uint8)  # sky, path, mud, tall grass
    gt = np.array([[255, 255], [1, 0], [1, 1]], dtype=np.uint8)
    mask = np.array([[1, 0], [1, 1], [0, 0]], dtype=bool)
    trav = mask.astype(np.float32)
    pc = per_class_scores([cls], [trav], [mask], [gt])
    assert set(pc) == {"sky", "path", "mud", "tall_grass"}
    assert pc["sky"]["fraction"] == pytest.approx(2 / 6) and pc["sky"]["accuracy"] is None
    assert pc["path"]["traversable_rate"] == pytest.approx(0.5)
    assert pc["path"]["accuracy"] == pytest.approx(0.5)
    assert pc["mud"]["traversable_rate"] == 1.0 and pc["mud"]["accuracy"] == 0.0
    assert pc["tall_grass"]["traversable_rate"] == 0.0


def test_cli_demo_picks_the_world_and_reports_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(small(sim={"demo_duration": 2.0, "n_held_out": 2})))
    out = tmp_path / "forest"
    args = ["demo", "--config", str(cfg), "--quiet"]
    # the background learner's steps depend on the machine: 6 s of demonstration leave it the
    # wall time of ~9 frames after the first supervised node (2 s left it too little to be sure)
    thread = ["--set", "demo.learning=thread", "--set", "sim.demo_duration=6.0"]
    assert main([*args, *thread, "--world", "forest", "--seed", "3", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert (m["world"], m["seed"], m["demo_seconds"], m["held_out_views"]) == ("forest", 3, 6.0, 2)
    assert m["learning"] == "thread" and m["learning_steps"] >= 1
    curve = json.loads((out / "curve.json").read_text())
    assert len(curve["losses"]["total"]) == m["learning_steps"]
    assert json.loads(capsys.readouterr().out)["world"] == "forest"
    # the flat test world has no held-out views: the run completes, its scores are null
    assert main([*args, "--world", "flat", "--out", str(tmp_path / "flat")]) == 0
    flat = json.loads((tmp_path / "flat" / "metrics.json").read_text())
    assert flat["held_out_views"] == 0 and flat["pixel_accuracy"] is None
    assert flat["overlays"] == []
    capsys.readouterr()
    assert main([*args, "--world", "moon", "--out", str(tmp_path / "moon")]) == 2
    assert "unknown world preset 'moon'" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    assert main([*args, "--world", "flat", "--out", str(tmp_path / "file")]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    assert main([*args, "--world", "flat", "--out", str(tmp_path / "file" / "run")]) == 2
    assert "file exists and is not a folder" in capsys.readouterr().err


def test_score_views_pools_known_pixels() -> None:
    gt = np.array([[255, 255], [0, 1], [0, 1], [255, 255]], dtype=np.uint8)  # 4 known pixels
    trav = np.array([[0.9, 0.9], [0.9, 0.3], [0.1, 0.8], [0.0, 0.0]], dtype=np.float32)
    mask = trav >= 0.5
    s = score_views([trav], [mask], [gt])
    # known: 4 pixels; (1, 0) and (1, 1) are wrong
    assert s.pixel_accuracy == pytest.approx(2 / 4)
    assert s.per_view_accuracy == pytest.approx((0.5,))
    assert s.auroc == pytest.approx(0.5)  # 0.3 and 0.8 each beat one of 0.9 and 0.1
    assert s.auroc_lower_half == pytest.approx(1.0)  # rows >= 2: only 0.1 against 0.8
    two = score_views([trav, trav], [mask, gt == 1], [gt, gt])
    assert two.pixel_accuracy == pytest.approx((2 + 4) / 8)  # pooled over views
    assert np.isnan(score_views([trav], [mask], [np.ones_like(gt)]).auroc)
    assert np.isnan(score_views([], [], []).pixel_accuracy)


def test_horizon_accuracy_counts_rows_below_as_traversable() -> None:
    gt = np.array([[0, 0], [255, 1], [1, 0]], dtype=np.uint8)
    # row 1: row 0 untraversable (2 right), rows 1-2 traversable: (1, 1) right, (2, 0) right
    assert horizon_accuracy([gt], 1.0) == pytest.approx(4 / 5)
    assert horizon_accuracy([gt], 0.0) == pytest.approx(2 / 5)
    assert np.isnan(horizon_accuracy([np.full((2, 2), 255, np.uint8)], 1.0))


def test_learning_curve_png(tmp_path: Path) -> None:
    evals = [EvalPoint(0, 0.0, 0.3, 0.5, 0.5, 0.5), EvalPoint(5, 1.0, 0.8, 0.9, 0.85, 0.4)]
    path = tmp_path / "c.png"
    plot_learning_curve(path, [1, 2, 3, 4, 5], {"total": [1.0, 0.8, 0.5, 0.4, 0.3]}, evals, 0.7)
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_demo_config_is_validated(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"demo.steps_per_frame must be >= 1, got 0"):
        load_config_dict({"demo": {"steps_per_frame": 0}})
    with pytest.raises(ConfigError, match=r"demo.input_size must be at least 32x32"):
        load_config_dict({"demo": {"input_size": [16, 16]}})
    with pytest.raises(InputError, match="unknown world preset"):
        run_demo(load_config_dict(small()), world="moon", out_dir=tmp_path / "never")
    assert not (tmp_path / "never").exists()


def test_learning_curve_shows_total_apart_and_names_the_baseline() -> None:
    evals = [EvalPoint(0, 0.0, 0.3, 0.5, 0.5, 0.5), EvalPoint(5, 1.0, 0.8, 0.9, 0.85, 0.4)]
    losses = {"total": [1.0, 0.8, 0.5, 0.4, 0.3], "w_trav L_trav": [1.0, 0.8, 0.5, 0.4, 0.3]}
    fig = learning_curve_figure([1, 2, 3, 4, 5], losses, evals, 0.7, "hilly seed 0")
    ax_total, ax_terms, ax_eval = fig.axes
    # the total has its own axes: a term equal to it cannot hide it
    assert [t.get_text() for t in ax_total.get_legend().get_texts()] == [
        "total loss (running mean)"
    ]
    assert "w_trav L_trav" in ax_terms.get_legend().get_texts()[0].get_text()
    labels = [t.get_text() for t in ax_eval.get_legend().get_texts()]
    assert "horizon baseline: pixel accuracy" in labels and "AUROC" in labels
    for ax in fig.axes:
        assert ax.get_xlabel() and ax.get_ylabel() and ax.get_title()
    assert "(" in ax_total.get_xlabel()  # units
    figure_to_rgb(fig)  # draw: the tick labels are made
    ticks = [t.get_text() for t in ax_total.get_yticklabels(minor=True) if t.get_text()]
    assert ticks and all("10^" not in t and "times" not in t for t in ticks)  # 0.5, not 5x10^-1
    assert {"0.3", "0.5"} <= set(ticks)
    assert len(learning_curve_figure([1, 2], {"total": [1.0, 0.5]}, evals).axes) == 2


def test_demo_progress_names_its_units_and_the_evaluation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = load_config_dict(small(sim={"demo_duration": 2.0, "n_held_out": 2}))
    run_demo(cfg, world="forest", seed=3, out_dir=tmp_path / "loud", progress=True)
    err = capsys.readouterr().err
    assert "wvn demo forest/3: 100%" in err and "2.0/2.0 simulated s" in err
    assert "held-out pixel acc=" in err
    assert "evaluating on 2 held-out views" in err
    run_demo(cfg, world="forest", seed=3, out_dir=tmp_path / "quiet", progress=False)
    assert capsys.readouterr().err == ""


def test_cli_demo_writes_a_rerun_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("rerun", reason="rerun-sdk absent: pip install -e '.[view]'")
    from rerun.chunk import RrdReader

    from wvn.view.rerun_sink import entity_paths

    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(small(sim={"demo_duration": 2.0, "n_held_out": 2})))
    rrd = tmp_path / "demo.rrd"
    args = ["demo", "--config", str(cfg), "--quiet", "--out", str(tmp_path / "out")]
    assert main([*args, "--view", "rerun", "--view-rrd", str(rrd)]) == 0
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    capsys.readouterr()
    rows: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream().collect().stream():
        path = chunk.entity_path.lstrip("/")
        rows[path] = rows.get(path, 0) + chunk.num_rows
    assert set(entity_paths(1, local_map=False)) <= set(rows)
    assert rows["camera0/traversability"] == rows["camera0/mask"] == m["frames"] > 0
