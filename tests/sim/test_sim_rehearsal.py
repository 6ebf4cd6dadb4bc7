"""The rehearsal drives the real demonstration in the real MuJoCo world, without a camera."""

from __future__ import annotations

import json

import pytest

from wvn.config import load_config_dict
from wvn.sim.rehearsal import main, rehearse


def test_the_rehearsal_reaches_the_lake_glance_and_stands_in_the_water() -> None:
    cfg = load_config_dict({})  # the default world settings: a world's layout depends on them
    r = rehearse(cfg, "grass-lake", 1)
    assert [g.kind for g in r.glances][:1] == ["water"]  # the lake first, then mud
    assert r.glances[0].started is not None and r.glances[0].started < 60.0
    assert r.seconds_on["water"] > 1.0  # it waded in
    assert sum(r.seconds_on.values()) == pytest.approx(cfg.sim.demo_duration, abs=0.2)
    assert 40.0 < r.distance < cfg.sim.demo_speed * cfg.sim.demo_duration
    plain = rehearse(load_config_dict({"demo": {"glance_kinds": []}}), "grass-lake", 1)
    assert plain.glances == [] and "water" not in plain.seconds_on  # the route skirts the lake


def test_a_glance_beyond_the_demonstration_is_planned_but_never_started(
    capsys: pytest.CaptureFixture[str],
) -> None:
    main(
        [
            "--world", "grass-lake", "--seeds", "1",
            "--set", "sim.demo_duration=10", "--set", "demo.glance_reach=null",
        ]
    )  # fmt: skip
    (line,) = capsys.readouterr().out.strip().splitlines()
    r = json.loads(line)
    assert r["seed"] == 1 and r["glances"] and all(g["started"] is None for g in r["glances"])
    assert "water" not in r["seconds_on"]
