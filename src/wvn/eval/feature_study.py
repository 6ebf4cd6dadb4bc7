"""Proxy feature study on RUGD frames: which backbone layers and input size to use (Study 3).

Protocol (all fixed, deterministic):

- data: the 12 RUGD frames of ``shared/data/rugd``, resized to ``S x S`` (``S`` = 224 or 448)
  like the pipeline's ``backbone.input_size``; labels resized nearest-neighbour;
- split: train on 8, test on 4 (:data:`TRAIN_FRAMES`, :data:`TEST_FRAMES`). The test frames are
  the later frame (``_02001``) of four sequences whose earlier frame is in training, as a robot
  tested further along the route it learned on;
- segments: SLIC (``n_segments=100, compactness=10, start_label=0``) on the resized image;
  per-segment features = mean of the backbone's dense features bilinearly up-sampled to the
  image (optionally standardised per channel first, with statistics of the training images,
  like the pipeline's ``FeatureStandardizer``);
- self-supervision: a bottom-centre trapezoid (the robot's path ahead; :func:`path_trapezoid`).
  A segment it touches is labelled with the traversable fraction of its pixels inside the
  trapezoid; all other segments get 0, as in the paper (III-C);
- classifier: logistic regression on the soft labels (each segment once as positive with weight
  ``y`` and once as negative with weight ``1 - y``; both classes reweighted to equal total weight
  so that 0.5 is a meaningful threshold), ``C`` = :data:`LOGREG_C`;
- metrics, on the lower half of each test frame, void pixels excluded: pixel accuracy at
  threshold 0.5 and AUROC (pixels of the 4 frames pooled). The 4 test frames hold ~0.5 M pixels
  but only ~400 segments, so differences below ~2 points are within noise.

Result (``python -m wvn.eval.feature_study``, 2 shared CPU cores, ~2 min; ``ms`` is the median
backbone time per image, measured in the same run, so only ratios mean anything)::

    TABLE_PLACEHOLDER

Choice: TODO.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from skimage.segmentation import slic
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import roc_auc_score

from wvn.config import BackboneConfig
from wvn.features.backbones import Backbone, build_backbone
from wvn.io.rugd import RugdDataset, traversable_mask, valid_mask

__all__ = [
    "LOGREG_C",
    "TEST_FRAMES",
    "TRAIN_FRAMES",
    "StudyResult",
    "Variant",
    "default_variants",
    "fit_soft_logreg",
    "main",
    "path_trapezoid",
    "run_study",
    "segment_labels",
    "segment_means",
]

TRAIN_FRAMES: tuple[str, ...] = (
    "creek_00001", "park-2_00501", "trail-11_00001", "trail-3_00001",
    "trail-4_00001", "trail-6_00001", "trail-6_02001", "village_00003",
)  # fmt: skip
"""The 8 training frames."""
TEST_FRAMES: tuple[str, ...] = ("park-2_02001", "trail-11_02001", "trail-3_02001", "trail-4_02001")
"""The 4 test frames: later frames of sequences seen in training."""

LOGREG_C = 0.1
"""Inverse L2 regularisation strength of the logistic regression."""
N_SEGMENTS = 100
COMPACTNESS = 10.0


@dataclass(frozen=True)
class Variant:
    """One backbone setting of the study."""

    name: str
    """Backbone name (``BackboneConfig.name``)."""
    layers: tuple[int, ...] = (5,)
    """EfficientNet-Lite0 stages (ignored by the other backbones)."""
    stride: int | None = None
    """``BackboneConfig.feature_stride``."""
    weights: str | None = None

    @property
    def label(self) -> str:
        if self.name == "efficientnet_lite0":
            layers = "+".join(str(s) for s in self.layers)
            return f"lite0[{layers}]" + (f"/s{self.stride}" if self.stride else "")
        return self.name

    def config(self, size: int) -> BackboneConfig:
        return BackboneConfig(
            name=self.name,  # type: ignore[arg-type]
            weights=self.weights,
            input_size=(size, size),
            layers=self.layers,
            feature_stride=self.stride,
        )


@dataclass
class StudyResult:
    """Scores of one variant at one input size and standardisation setting."""

    variant: str
    size: int
    standardize: bool
    feature_dim: int
    feature_map: tuple[int, int]
    pixel_accuracy: float
    auroc: float
    pixel_accuracy_full: float
    """Accuracy over the whole frame (not only the lower half), for reference."""
    ms_per_image: float
    per_frame_accuracy: dict[str, float] = field(default_factory=dict)


def default_variants() -> list[Variant]:
    """EfficientNet-Lite0 layer combinations (E <= 192) and the classical baseline."""
    lite = [
        ((5,), None), ((4,), None), ((6,), None), ((4, 5), None), ((3,), None),
        ((3, 5), None), ((3, 5), 16), ((2, 3, 5), 8), ((3, 4), None),
    ]  # fmt: skip
    return [Variant("efficientnet_lite0", layers, stride) for layers, stride in lite] + [
        Variant("classical")
    ]


def path_trapezoid(height: int, width: int) -> NDArray[np.bool_]:
    """``(H, W)`` bool mask of the robot's path ahead: a bottom-centre trapezoid.

    The bottom edge spans the central 40 % of the last row, the top edge the central 10 % at
    60 % of the height (about where the ground meets the trees in RUGD frames).
    """
    rows = np.arange(height)[:, None] + 0.5
    cols = np.arange(width)[None, :] + 0.5
    top, bottom = 0.6 * height, float(height)
    t = np.clip((rows - top) / (bottom - top), 0.0, 1.0)
    half = (0.05 + t * (0.20 - 0.05)) * width
    inside = (rows >= top) & (np.abs(cols - width / 2) <= half)
    return inside


def segment_means(features: torch.Tensor, segments: NDArray[np.integer], n: int) -> NDArray[np.float64]:
    """Per-segment mean ``(n, E)`` of dense features ``(E, h, w)`` up-sampled to ``segments`` ``(H, W)``."""
    h, w = segments.shape
    dense = F.interpolate(features[None].float(), size=(h, w), mode="bilinear", align_corners=False)[0]
    flat = dense.reshape(dense.shape[0], -1).T.double()
    idx = torch.from_numpy(segments.reshape(-1).astype(np.int64))
    sums = torch.zeros(n, flat.shape[1], dtype=torch.float64).index_add_(0, idx, flat)
    counts = torch.bincount(idx, minlength=n).clamp(min=1).double()
    return (sums / counts[:, None]).numpy()


def segment_labels(
    segments: NDArray[np.integer], traversable: NDArray[np.bool_], valid: NDArray[np.bool_], path: NDArray[np.bool_], n: int
) -> NDArray[np.float64]:
    """``(n,)`` soft labels: traversable fraction of each segment's valid pixels on ``path``; 0 off it."""
    seg = segments.reshape(-1)
    on = (path & valid).reshape(-1)
    hits = np.bincount(seg[on], minlength=n).astype(np.float64)
    trav = np.bincount(seg[on], weights=traversable.reshape(-1)[on].astype(np.float64), minlength=n)
    return np.where(hits > 0, trav / np.maximum(hits, 1.0), 0.0)


def fit_soft_logreg(x: NDArray[np.float64], y: NDArray[np.float64], c: float = LOGREG_C) -> LogisticRegression:
    """Class-balanced logistic regression on soft labels ``y`` in ``[0, 1]`` for samples ``x`` ``(n, E)``."""
    pos, neg = y.sum(), (1.0 - y).sum()
    w = np.concatenate([y / max(pos, 1e-9), (1.0 - y) / max(neg, 1e-9)]) * len(y)
    xx = np.concatenate([x, x])
    yy = np.concatenate([np.ones(len(y)), np.zeros(len(y))])
    keep = w > 0
    model = LogisticRegression(C=c, max_iter=2000)
    model.fit(xx[keep], yy[keep], sample_weight=w[keep])
    return model


@dataclass
class _Frame:
    name: str
    image: NDArray[np.uint8]
    traversable: NDArray[np.bool_]
    valid: NDArray[np.bool_]
    segments: NDArray[np.int64]
    n_segments: int


def _prepare(ds: RugdDataset, names: Sequence[str], size: int) -> list[_Frame]:
    frames = []
    for name in names:
        s = ds[name]
        image = cv2.resize(s.image, (size, size), interpolation=cv2.INTER_AREA)
        ids = cv2.resize(s.class_ids.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST)
        seg = slic(image, n_segments=N_SEGMENTS, compactness=COMPACTNESS, start_label=0).astype(np.int64)
        frames.append(_Frame(name, image, traversable_mask(ids), valid_mask(ids), seg, int(seg.max()) + 1))
    return frames


def _features(backbone: Backbone, frames: list[_Frame]) -> tuple[list[torch.Tensor], float]:
    out, times = [], []
    for f in frames:
        x = torch.from_numpy(f.image).permute(2, 0, 1)[None].float() / 255.0
        t0 = time.perf_counter()
        out.append(backbone(x)[0])
        times.append(time.perf_counter() - t0)
    return out, 1000.0 * statistics.median(times)


def _standardizer(feats: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    flat = torch.cat([f.reshape(f.shape[0], -1) for f in feats], dim=1).double()
    return flat.mean(dim=1).float(), flat.std(dim=1).clamp(min=1e-6).float()


def _evaluate(
    model: LogisticRegression, frames: list[_Frame], x_test: list[NDArray[np.float64]]
) -> tuple[float, float, float, dict[str, float]]:
    scores, truth, correct_full, n_full, per_frame = [], [], 0, 0, {}
    for f, x in zip(frames, x_test, strict=True):
        prob = model.predict_proba(x)[:, 1][f.segments]
        lower = np.zeros_like(f.valid)
        lower[f.valid.shape[0] // 2 :] = True
        m = lower & f.valid
        scores.append(prob[m])
        truth.append(f.traversable[m])
        per_frame[f.name] = float(((prob[m] >= 0.5) == f.traversable[m]).mean())
        correct_full += int(((prob >= 0.5) == f.traversable)[f.valid].sum())
        n_full += int(f.valid.sum())
    s, t = np.concatenate(scores), np.concatenate(truth)
    return float(((s >= 0.5) == t).mean()), float(roc_auc_score(t, s)), correct_full / n_full, per_frame


def run_study(
    root: Path,
    variants: Sequence[Variant] | None = None,
    sizes: Sequence[int] = (224, 448),
    standardize: Sequence[bool] = (True, False),
    log: bool = True,
) -> list[StudyResult]:
    """Run the protocol of the module docstring; one result per variant, size and standardisation."""
    torch.manual_seed(0)
    ds = RugdDataset(root)
    variants = list(variants) if variants is not None else default_variants()
    results = []
    for size in sizes:
        train = _prepare(ds, TRAIN_FRAMES, size)
        test = _prepare(ds, TEST_FRAMES, size)
        path = path_trapezoid(size, size)
        y = np.concatenate(
            [segment_labels(f.segments, f.traversable, f.valid, path, f.n_segments) for f in train]
        )
        for v in variants:
            backbone = build_backbone(v.config(size))
            f_train, ms = _features(backbone, train)
            f_test, _ = _features(backbone, test)
            for std in standardize:
                mean, sd = _standardizer(f_train) if std else (torch.tensor(0.0), torch.tensor(1.0))

                def pooled(fs: list[torch.Tensor], frames: list[_Frame]) -> list[NDArray[np.float64]]:
                    return [
                        segment_means((f - mean.view(-1, 1, 1)) / sd.view(-1, 1, 1) if std else f, fr.segments, fr.n_segments)
                        for f, fr in zip(fs, frames, strict=True)
                    ]

                x_train = np.concatenate(pooled(f_train, train))
                model = fit_soft_logreg(x_train, y)
                acc, auc, acc_full, per_frame = _evaluate(model, test, pooled(f_test, test))
                r = StudyResult(
                    v.label, size, std, backbone.feature_dim, tuple(f_train[0].shape[-2:]),  # type: ignore[arg-type]
                    acc, auc, acc_full, ms, per_frame,
                )
                results.append(r)
                if log:
                    print(_row(r), file=sys.stderr, flush=True)
    return results


HEADER = f"{'variant':<22} {'size':>4} {'std':>3} {'E':>4} {'map':>7} {'acc':>6} {'auroc':>6} {'acc_all':>7} {'ms':>6}"


def _row(r: StudyResult) -> str:
    fmap = f"{r.feature_map[0]}x{r.feature_map[1]}"
    return (
        f"{r.variant:<22} {r.size:>4} {'y' if r.standardize else 'n':>3} {r.feature_dim:>4} {fmap:>7} "
        f"{r.pixel_accuracy:>6.3f} {r.auroc:>6.3f} {r.pixel_accuracy_full:>7.3f} {r.ms_per_image:>6.1f}"
    )


def format_table(results: Sequence[StudyResult]) -> str:
    """The results as a fixed-width text table."""
    return "\n".join([HEADER, *(_row(r) for r in results)])


def _default_root() -> Path:
    shared = os.environ.get("WVN_SHARED_DATA")
    base = Path(shared) if shared else Path(__file__).resolve().parents[4] / "shared" / "data"
    return base / "rugd"


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: ``python -m wvn.eval.feature_study [--json out.json] [--root DIR] [--sizes 224 448]``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0] if __doc__ else None)
    parser.add_argument("--root", type=Path, default=_default_root(), help="RUGD folder")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--sizes", type=int, nargs="+", default=[224, 448])
    parser.add_argument(
        "--vit", action="append", default=[], metavar="NAME=PATH",
        help="also evaluate a ViT backbone with local weights, e.g. dino_vits8=/ckpt/dino_deitsmall8_pretrain.pth",
    )  # fmt: skip
    args = parser.parse_args(argv)
    variants = default_variants()
    for item in args.vit:
        name, _, path = item.partition("=")
        variants.append(Variant(name, weights=path))
    t0 = time.perf_counter()
    results = run_study(args.root, variants, args.sizes)
    print(format_table(results))
    print(f"# {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    "train_frames": TRAIN_FRAMES,
                    "test_frames": TEST_FRAMES,
                    "logreg_C": LOGREG_C,
                    "results": [asdict(r) for r in results],
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
