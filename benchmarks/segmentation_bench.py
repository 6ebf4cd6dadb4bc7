"""Speed and quality of the weak segmentation and of segment pooling (paper III-A).

Segmentations of the RUGD sample frames (``../shared/data/rugd``, or ``$WVN_SHARED_DATA/rugd``),
resized to ``S x S`` (image: area averaging; annotation: nearest), are scored against the
annotated class regions: boundary recall (``BR``, 2 px tolerance), undersegmentation error
(``UE``, Neubert and Protzel), achievable segmentation accuracy (``ASA``) and the segment count.
Times are per-frame medians in ms, methods interleaved so that load from other processes hits
them alike; ``x skimage`` is scikit-image's time over the method's, in the same run.

Pooling times ``segment_mean`` of ``E`` random features at strides 8, 14 and 16 against
upsampling the features and ``index_add_`` (the straightforward way).

Usage:
    python benchmarks/segmentation_bench.py [--sizes 224 448] [--repeats 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from skimage.segmentation import slic as skimage_slic

from wvn.config import SegmentationConfig
from wvn.features.pooling import PoolMode, segment_mean
from wvn.features.segmentation import (
    achievable_segmentation_accuracy,
    boundary_recall,
    grid_segments,
    segment,
    slic,
    undersegmentation_error,
)
from wvn.io.rugd import RugdDataset

Method = Callable[[NDArray[np.uint8]], NDArray[Any]]
DEFAULT_DATA = Path(
    os.environ.get("WVN_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)


def methods(n: int, compactness: float) -> dict[str, Method]:
    """The segmenters compared; the first is the reference the speed-ups are relative to."""
    cfg = SegmentationConfig(n_segments=n, compactness=compactness)
    return {
        f"skimage slic n={n}": lambda im: skimage_slic(
            im, n_segments=n, compactness=compactness, start_label=0
        ),
        # scikit-image's connectivity step leaves ~60 % of n; this row matches wvn's segment count.
        f"skimage slic n={round(1.5 * n)}": lambda im: skimage_slic(
            im, n_segments=round(1.5 * n), compactness=compactness, start_label=0
        ),
        "wvn segment (default cfg)": lambda im: segment(im, cfg),
        "wvn slic full-res 3 it": lambda im: slic(im, n, compactness, iterations=3, min_cell=0),
        "wvn slic full-res 10 it": lambda im: slic(im, n, compactness, iterations=10, min_cell=0),
        "wvn slic 10 it": lambda im: slic(im, n, compactness, iterations=10),
        "grid": lambda im: grid_segments(im.shape[0], im.shape[1], n),
    }


def load_frames(root: Path, size: int) -> list[tuple[NDArray[np.uint8], NDArray[np.int64]]]:
    """RUGD frames as ``(S, S, 3)`` uint8 images and ``(S, S)`` class ids."""
    out = []
    dataset = RugdDataset(root)
    for i in range(len(dataset)):
        sample = dataset[i]
        img = cv2.resize(sample.image, (size, size), interpolation=cv2.INTER_AREA)
        ids = cv2.resize(
            sample.class_ids.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST
        )
        out.append((np.ascontiguousarray(img, np.uint8), np.asarray(ids, np.int64)))
    return out


def _time_ms(fn: Callable[[Any], object], arg: Any) -> float:
    t = time.perf_counter()
    fn(arg)
    return (time.perf_counter() - t) * 1e3


def bench_segmentation(
    frames: list[tuple[NDArray[np.uint8], NDArray[np.int64]]],
    repeats: int,
    n: int,
    compactness: float,
) -> list[dict[str, Any]]:
    ms = methods(n, compactness)
    times: dict[str, list[float]] = {k: [] for k in ms}
    for fn in ms.values():  # warm-up
        fn(frames[0][0])
    for _ in range(repeats):
        for img, _ids in frames:
            for name, fn in ms.items():
                times[name].append(_time_ms(fn, img))
    rows = []
    ref = None
    for name, fn in ms.items():
        q: dict[str, list[float]] = {"br": [], "ue": [], "asa": [], "n": []}
        for img, ids in frames:
            seg = fn(img)
            q["br"].append(boundary_recall(seg, ids))
            q["ue"].append(undersegmentation_error(seg, ids))
            q["asa"].append(achievable_segmentation_accuracy(seg, ids))
            q["n"].append(len(np.unique(seg)))
        t = statistics.median(times[name])
        ref = t if ref is None else ref
        rows.append(
            {
                "method": name,
                "ms": t,
                "speedup_vs_skimage": ref / t,
                **{k: float(np.mean(v)) for k, v in q.items()},
            }
        )
    return rows


def _pool(feats: torch.Tensor, mode: PoolMode, seg: torch.Tensor) -> torch.Tensor:
    return segment_mean(feats, seg, int(seg.max()) + 1, mode)


def _pool_by_upsampling(feats: torch.Tensor, mode: str, seg: torch.Tensor) -> torch.Tensor:
    """The straightforward way: upsample the features to the image, then sum per segment."""
    n, dim = int(seg.max()) + 1, feats.shape[0]
    up = torch.nn.functional.interpolate(feats[None], size=tuple(seg.shape), mode=mode)[0]
    sums = torch.zeros(n, dim).index_add_(0, seg.reshape(-1), up.reshape(dim, -1).T)
    return sums / torch.bincount(seg.reshape(-1), minlength=n).clamp(min=1)[:, None]


def bench_pooling(
    frames: list[tuple[NDArray[np.uint8], NDArray[np.int64]]],
    repeats: int,
    dim: int,
    cfg: SegmentationConfig,
) -> list[dict[str, Any]]:
    size = frames[0][0].shape[0]
    gen = torch.Generator().manual_seed(0)
    segs = [torch.from_numpy(segment(img, cfg).astype(np.int64)) for img, _ in frames[:4]]
    rows = []
    for stride in (8, 14, 16):
        h = size // stride
        feats = torch.randn(dim, h, h, generator=gen)

        cands: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
            "segment_mean nearest": partial(_pool, feats, "nearest"),
            "segment_mean bilinear": partial(_pool, feats, "bilinear"),
            "upsample nearest + index_add_": partial(_pool_by_upsampling, feats, "nearest"),
            "upsample bilinear + index_add_": partial(_pool_by_upsampling, feats, "bilinear"),
        }
        times: dict[str, list[float]] = {k: [] for k in cands}
        for _ in range(repeats):
            for seg in segs:
                for name, fn in cands.items():
                    times[name].append(_time_ms(fn, seg))
        for name in cands:
            rows.append(
                {"stride": stride, "grid": h, "method": name, "ms": statistics.median(times[name])}
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA / "rugd", help="RUGD folder")
    p.add_argument("--sizes", type=int, nargs="+", default=[224, 448])
    p.add_argument("--repeats", type=int, default=3, help="timing rounds over all frames")
    p.add_argument("--n-segments", type=int, default=100)
    p.add_argument("--compactness", type=float, default=10.0)
    p.add_argument("--dim", type=int, default=100, help="feature channels E for pooling")
    p.add_argument("--torch-threads", type=int, default=None, help="torch.set_num_threads")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    args = p.parse_args(argv)
    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)
    cfg = SegmentationConfig(n_segments=args.n_segments, compactness=args.compactness)
    result: dict[str, Any] = {
        "torch_threads": torch.get_num_threads(),
        "cv2_threads": cv2.getNumThreads(),
        "n_segments": args.n_segments,
        "compactness": args.compactness,
        "sizes": {},
    }
    for size in args.sizes:
        frames = load_frames(args.data, size)
        seg_rows = bench_segmentation(frames, args.repeats, args.n_segments, args.compactness)
        pool_rows = bench_pooling(frames, args.repeats, args.dim, cfg)
        result["sizes"][str(size)] = {"segmentation": seg_rows, "pooling": pool_rows}
        print(f"\n== {size}x{size}, {len(frames)} RUGD frames, n_segments={args.n_segments}")
        head = ("method", "ms", "x skimage", "BR", "UE", "ASA", "n")
        print("{:28s} {:>7s} {:>9s} {:>6s} {:>6s} {:>6s} {:>6s}".format(*head))
        for r in seg_rows:
            print(
                f"{r['method']:28s} {r['ms']:7.2f} {r['speedup_vs_skimage']:9.1f} "
                f"{r['br']:6.3f} {r['ue']:6.3f} {r['asa']:6.3f} {r['n']:6.1f}"
            )
        print(f"\n{'pooling (E=' + str(args.dim) + ')':32s} {'stride':>6s} {'ms':>7s}")
        for r in pool_rows:
            print(f"{r['method']:32s} {r['stride']:6d} {r['ms']:7.2f}")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
