"""Regenerate the screenshots of docs/OUTPUTS.md (about three minutes on 2 CPU cores).

Runs a short ``wvn demo`` (15 simulated seconds, 128x128 frames), records the same kind of
demonstration to a bag and replays it as ``wvn run`` would, a short ``wvn nav`` (two goals), the
quick ``wvn eval speed`` on one world, and one fold of the offline protocol
(``python -m wvn.eval.offline``) on the RUGD sample when it is present; then copies one picture
of each kind, downscaled, into ``docs/images/``.

Usage: ``python tools/make_output_screenshots.py [--out docs/images] [--work /tmp/wvn-shots]``
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

from wvn.cli import main as wvn_main
from wvn.config import load_config_dict, merge_dicts
from wvn.errors import InputError
from wvn.eval.offline import load_frames, run_fold
from wvn.replay import replay
from wvn.sim import build_world
from wvn.sim.demo import run_demo
from wvn.sim.nav_tasks import run_nav
from wvn.sim.recorder import record_demonstration

SHORT = {
    "sim": {"demo_duration": 15.0, "image_height": 128, "image_width": 128, "n_held_out": 6},
    "demo": {"input_size": [128, 128], "n_overlays": 2, "overlay_views": 2, "eval_every": 10},
    "segmentation": {"n_segments": 80},
    "replay": {"overlay_every": 10, "max_overlays": 2},
}
NAV = {"nav": {"n_goals": 2, "goal_timeout": 15.0, "strip_frames": 4}}
"""``wvn nav`` on top of :data:`SHORT`: two goals of at most 15 simulated s each."""
MAX_WIDTH = 900
"""Width the screenshots are downscaled to, px (keeps docs/images small)."""
WIDE = 1400
"""Width of the three-panel ``wvn nav`` top-down view, px (its legend stays readable)."""


def shrink(src: Path, dst: Path, max_width: int = MAX_WIDTH) -> None:
    """Copy the PNG ``src`` to ``dst``, downscaled to at most ``max_width`` px wide."""
    img = cv2.imread(str(src))
    if img is None:
        raise FileNotFoundError(src)
    if img.shape[1] > max_width:
        h = round(img.shape[0] * max_width / img.shape[1])
        img = cv2.resize(img, (max_width, h), interpolation=cv2.INTER_AREA)
    dst.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(dst), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{dst} {dst.stat().st_size // 1024} KiB")


def demo_shots(work: Path, out: Path) -> None:
    cfg = load_config_dict(SHORT)
    m = run_demo(cfg, world="hilly", seed=0, out_dir=work / "demo", progress=False)
    shrink(work / "demo" / "learning_curve.png", out / "demo_learning_curve.png")
    shrink(work / "demo" / "world_map.png", out / "demo_world_map.png")
    shrink(work / "demo" / m["overlays"][-1], out / "demo_overlay.png")


def run_shots(work: Path, out: Path) -> None:
    cfg = load_config_dict(SHORT)
    bag = work / "walk"
    record_demonstration(bag, build_world("hilly", 0, cfg.sim), cfg, duration=15.0)
    m = replay(bag, work / "run", cfg)
    shrink(work / "run" / m["overlays"][-1], out / "run_overlay.png")


def nav_shots(work: Path, out: Path) -> None:
    cfg = load_config_dict(merge_dicts(SHORT, NAV))
    run_nav(cfg, world="forest", seed=0, out_dir=work / "nav", progress=False)
    shrink(work / "nav" / "topdown.png", out / "nav_topdown.png", WIDE)
    shrink(work / "nav" / "camera_strip.png", out / "nav_camera_strip.png")


def eval_shots(work: Path, out: Path) -> None:
    args = ["eval", "speed", "--quick", "--worlds", "hilly", "--no-rugd", "--quiet"]
    if wvn_main([*args, "--out", str(work / "eval"), "--cache-dir", str(work / "cache")]) != 0:
        raise RuntimeError("wvn eval speed --quick failed")
    shrink(work / "eval" / "speed.png", out / "eval_speed.png")


def offline_shots(work: Path, out: Path) -> None:
    try:
        frames = load_frames("rugd")
    except (InputError, OSError) as exc:  # the sample is optional
        print(f"offline screenshot skipped: {exc}")
        return
    groups = sorted({f.group for f in frames})
    test = [i for i, f in enumerate(frames) if f.group == groups[0]][:1]
    train = [i for i, f in enumerate(frames) if f.group != groups[0]]
    cfg = load_config_dict({"segmentation": {"n_segments": 80}})
    run_fold(frames, train, test, cfg, [100], overlay_dir=work / "offline")
    shrink(sorted((work / "offline").glob("*.png"))[0], out / "offline_overlay.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument("--work", type=Path, default=None, help="scratch folder (default: temp)")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="wvn-shots-"))
    np.random.seed(0)
    demo_shots(work, args.out)
    run_shots(work, args.out)
    nav_shots(work, args.out)
    eval_shots(work, args.out)
    offline_shots(work, args.out)
    total = sum(p.stat().st_size for p in args.out.glob("*.png"))
    print(f"{args.out}: {total // 1024} KiB in all; scratch outputs under {work}")


if __name__ == "__main__":
    main()
