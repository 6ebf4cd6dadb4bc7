"""Tables (markdown), numbers (JSON) and figures (PNG) of the studies, in the paper's layout.

Aggregation: per (dataset, column, seed) the mean over folds (RUGD's held-out sequences; one fold
in a world), then the mean and the standard deviation (``ddof = 0``) of those over the seeds,
as the paper's ``mean +/- std`` over 5 seeds. Accuracies are printed in percent like the paper.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from wvn.eval.studies.jobs import OBJECTIVES, RUGD
from wvn.eval.visualize import save_figure

__all__ = ["PAPER", "aggregate", "figure", "markdown"]

METRICS = ("accuracy", "self_accuracy", "auroc", "auroc_lower", "horizon", "update_s", "train_s")

DATASET_NAMES = {"hilly": "Hilly", "forest": "Forest", "grass-lake": "Grass-lake", RUGD: "RUGD"}
METHOD_NAMES = {"rf": "RF", "svm_rbf": "SVC-RBF", "svm_poly": "SVC-Poly", "wvn": "WVN"}
OBJECTIVE_NAMES = {
    "trav": "Trav",
    "fixed": "Fixed-Threshold",
    "anomaly": "Anom",
    "wvn": "WVN",
    "wvn_roc": "WVN (ROC@FPR)",
}

PAPER: dict[str, dict[str, dict[str, float]]] = {
    "methods": {
        "hilly": {"rf": 71.36, "svm_rbf": 65.46, "svm_poly": 73.96, "wvn": 81.05},
        "forest": {"rf": 83.07, "svm_rbf": 74.66, "svm_poly": 76.28, "wvn": 82.45},
        "grass-lake": {"rf": 59.16, "svm_rbf": 63.64, "svm_poly": 69.02, "wvn": 78.21},
    },
    "objective": {
        "hilly": {"trav": 65.46, "fixed": 73.96, "anomaly": 72.92, "wvn": 81.05},
        "forest": {"trav": 74.66, "fixed": 76.28, "anomaly": 70.31, "wvn": 82.45},
        "grass-lake": {"trav": 63.64, "fixed": 69.02, "anomaly": 77.64, "wvn": 78.21},
    },
    "adaptation": {
        "hilly": {"hilly": 81.05, "forest": 82.14, "grass-lake": 82.14},
        "forest": {"hilly": 75.86, "forest": 82.45, "grass-lake": 75.80},
        "grass-lake": {"hilly": 77.49, "forest": 73.22, "grass-lake": 78.21},
    },
}
"""The paper's *GT* accuracies (Tab. II, III, V; its Grass is our grass-lake)."""

MATRIX_CMAP = "viridis"
"""Colour map of the adaptation matrices (Fig. 9), scaled to each panel's accuracies."""
HEATMAP_CMAP = "magma"
"""Colour map of the speed heatmaps (Fig. 10), scaled to each panel's accuracies."""


def _accuracy_label(cmap: str, low: str, high: str) -> str:
    """A colour bar's label: the map, the quantity and what its ends (this panel's range) mean."""
    return f"{cmap}: GT pixel accuracy (%)\n{low} lowest .. {high} highest here"


def _stat(values: Sequence[float]) -> dict[str, float]:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    return {"mean": float(np.mean(v)), "std": float(np.std(v)), "n": len(v)}


def aggregate(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """``{dataset: {column: {metric: {mean, std, n}}}}`` (speed: per-step curves too)."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    keys = sorted({(r["dataset"], r["column"]) for r in rows}, key=str)
    for ds, col in keys:
        rs = [r for r in rows if r["dataset"] == ds and r["column"] == col]
        seeds = sorted({r["seed"] for r in rs})
        cell: dict[str, Any] = {}
        for m in METRICS:
            if any(m in r for r in rs):
                per_seed = [_mean([r.get(m) for r in rs if r["seed"] == s]) for s in seeds]
                cell[m] = _stat(per_seed)
        if any("accuracy_curve" in r for r in rs):
            curves = np.array([r["accuracy_curve"] for r in rs], dtype=np.float64)
            cell["steps"] = list(rs[0]["steps"])
            cell["accuracy_curve"] = curves.mean(0).tolist()
            cell["accuracy_curve_std"] = curves.std(0).tolist()
        out.setdefault(ds, {})[col] = cell
    return out


def _mean(values: Sequence[Any]) -> float:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return float(np.mean(v)) if v else float("nan")


def _pct(cell: Mapping[str, Any] | None, metric: str = "accuracy") -> str:
    if not cell or metric not in cell or not math.isfinite(cell[metric]["mean"]):
        return "-"
    s = cell[metric]
    return f"{100 * s['mean']:.2f} ± {100 * s['std']:.2f}"


def _num(cell: Mapping[str, Any] | None, metric: str, scale: float = 1.0, fmt: str = ".3f") -> str:
    if not cell or metric not in cell or not math.isfinite(cell[metric]["mean"]):
        return "-"
    return format(scale * cell[metric]["mean"], fmt)


def _datasets(agg: Mapping[str, Any]) -> list[str]:
    order = ["hilly", "forest", "grass-lake", RUGD]
    return [d for d in order if d in agg] + sorted(d for d in agg if d not in order)


def _paper_table(
    agg: Mapping[str, Any], columns: Mapping[str, str], paper: Mapping[str, Any]
) -> list[str]:
    head = "| Env | Metric | " + " | ".join(columns.values()) + " |"
    lines = [head, "|---|---|" + "---:|" * len(columns)]
    for ds in _datasets(agg):
        name = DATASET_NAMES.get(ds, ds)
        cells = agg[ds]
        lines.append(
            f"| **{name}** | *GT* | " + " | ".join(_pct(cells.get(c)) for c in columns) + " |"
        )
        if ds != RUGD:
            lines.append(
                "|  | *SELF* | "
                + " | ".join(_pct(cells.get(c), "self_accuracy") for c in columns)
                + " |"
            )
        if ds in paper:
            lines.append(
                "|  | paper *GT* | "
                + " | ".join(f"{paper[ds][c]:.2f}" if c in paper[ds] else "-" for c in columns)
                + " |"
            )
    return lines


def _detail_table(agg: Mapping[str, Any], columns: Mapping[str, str], cost: bool) -> list[str]:
    head = "| Env | Column | acc | AUROC | AUROC lower half | horizon line |"
    head += " update (ms) | training (s) |" if cost else ""
    lines = [head, "|---|---|---:|---:|---:|---:|" + ("---:|---:|" if cost else "")]
    for ds in _datasets(agg):
        for c, label in columns.items():
            cell = agg[ds].get(c)
            if cell is None:
                continue
            line = (
                f"| {DATASET_NAMES.get(ds, ds)} | {label} | {_num(cell, 'accuracy')} | "
                f"{_num(cell, 'auroc')} | {_num(cell, 'auroc_lower')} | {_num(cell, 'horizon')} |"
            )
            if cost:
                line += (
                    f" {_num(cell, 'update_s', 1000, '.2f')} | {_num(cell, 'train_s', 1, '.2f')} |"
                )
            lines.append(line)
    return lines


def _feature_columns(agg: Mapping[str, Any]) -> list[str]:
    seen: dict[str, None] = {}
    for cells in agg.values():
        for c in cells:
            seen.setdefault(c.split("|")[0], None)
    return list(seen)


def _features_md(agg: Mapping[str, Any], extra: Mapping[str, Any]) -> list[str]:
    objectives = [
        o for o in OBJECTIVES if any(c.endswith(f"|{o}") for d in agg.values() for c in d)
    ]
    head = "| Env | Backbone | Param | Time / image (ms, here) |"
    for o in objectives:
        head += f" *GT* ({o}) | *SELF* ({o}) | AUROC ({o}) | AUROC lower ({o}) |"
    lines = [head, "|---|---|---:|---:|" + "---:|---:|---:|---:|" * len(objectives)]
    info = extra.get("backbones", {})
    for ds in _datasets(agg):
        for v in _feature_columns(agg):
            cells = [agg[ds].get(f"{v}|{o}") for o in objectives]
            if all(c is None for c in cells):
                continue
            b = info.get(v, {})
            par = f"{b['params'] / 1e6:.2f}M" if "params" in b else "-"
            ms = f"{1000 * b['seconds_per_image']:.0f}" if "seconds_per_image" in b else "-"
            line = f"| {DATASET_NAMES.get(ds, ds)} | {v} | {par} | {ms} |"
            for c in cells:
                line += (
                    f" {_pct(c)} | {_pct(c, 'self_accuracy')} | {_num(c, 'auroc')} | "
                    f"{_num(c, 'auroc_lower')} |"
                )
            lines.append(line)
    return lines


def _adaptation_md(agg: Mapping[str, Any]) -> list[str]:
    worlds = _datasets(agg)
    lines = []
    for mode, title in (("none", "without adaptation"), ("adapted", "after the short adaptation")):
        lines += [
            f"*GT* accuracy (%), {title}; rows: training world, columns: test world",
            "",
            "| Training | " + " | ".join(f"**{DATASET_NAMES.get(w, w)}**" for w in worlds) + " |",
            "|---|" + "---:|" * len(worlds),
        ]
        for a in worlds:
            lines.append(
                f"| **{DATASET_NAMES.get(a, a)}** | "
                + " | ".join(_pct(agg[a].get(f"{b}|{mode}")) for b in worlds)
                + " |"
            )
        lines.append("")
    paper = PAPER["adaptation"]
    if all(w in paper for w in worlds):
        lines += [
            "The paper's Tab. V (*GT*, %):",
            "",
            "| Training | " + " | ".join(DATASET_NAMES[w] for w in worlds) + " |",
            "|---|" + "---:|" * len(worlds),
        ]
        lines += [
            f"| {DATASET_NAMES[a]} | " + " | ".join(f"{paper[a][b]:.2f}" for b in worlds) + " |"
            for a in worlds
        ]
    return lines


def _speed_md(agg: Mapping[str, Any]) -> list[str]:
    lines = []
    for ds in _datasets(agg):
        cols = sorted(agg[ds], key=float)
        steps = agg[ds][cols[0]]["steps"]
        picks = sorted({i for i in np.linspace(0, len(steps) - 1, 6).round().astype(int)})
        lines += [
            f"**{DATASET_NAMES.get(ds, ds)}**: *GT* accuracy (%) after N learning steps, by "
            "share of the training demonstration",
            "",
            "| data | " + " | ".join(f"{steps[i]}" for i in picks) + " |",
            "|---:|" + "---:|" * len(picks),
        ]
        for c in cols:
            curve = agg[ds][c]["accuracy_curve"]
            lines.append(
                f"| {100 * float(c):.0f} % | "
                + " | ".join(f"{100 * curve[i]:.1f}" for i in picks)
                + " |"
            )
        lines.append("")
    return lines


def markdown(study: str, agg: Mapping[str, Any], extra: Mapping[str, Any]) -> str:
    """The study's markdown: the paper-layout table, then every metric."""
    title = {
        "methods": "Learning methods (Tab. II)",
        "objective": "Training objective (Tab. III)",
        "features": "Features (Tab. IV)",
        "adaptation": "Scene adaptation (Fig. 9 / Tab. V)",
        "speed": "Adaptation speed vs data size (Fig. 10)",
    }[study]
    lines = [f"### {title}", "", str(extra.get("caption", "")), ""]
    if study == "methods":
        cols = METHOD_NAMES
        lines += [*_paper_table(agg, cols, PAPER["methods"]), "", *_detail_table(agg, cols, True)]
    elif study == "objective":
        cols = {k: OBJECTIVE_NAMES[k] for k in OBJECTIVES}
        lines += [
            *_paper_table(agg, cols, PAPER["objective"]),
            "",
            *_detail_table(agg, cols, False),
        ]
    elif study == "features":
        lines += _features_md(agg, extra)
    elif study == "adaptation":
        lines += _adaptation_md(agg)
    else:
        lines += _speed_md(agg)
    return "\n".join(lines).rstrip() + "\n"


# --- figures ------------------------------------------------------------------------------------


def _bars(agg: Mapping[str, Any], columns: Mapping[str, str], title: str) -> Figure:
    datasets = _datasets(agg)
    fig = Figure(
        figsize=(max(6.0, 1.6 * len(datasets) * len(columns) / 3), 4.0), layout="constrained"
    )
    ax = fig.subplots()
    width = 0.8 / len(columns)
    x = np.arange(len(datasets))
    for i, (c, label) in enumerate(columns.items()):
        cells = [agg[d].get(c) or {} for d in datasets]
        mean = [100 * cell["accuracy"]["mean"] if "accuracy" in cell else np.nan for cell in cells]
        std = [100 * cell["accuracy"]["std"] if "accuracy" in cell else 0.0 for cell in cells]
        ax.bar(
            x + (i - (len(columns) - 1) / 2) * width, mean, width, yerr=std, capsize=3, label=label
        )
    horizon = [
        100 * agg[d][next(iter(agg[d]))].get("horizon", {}).get("mean", np.nan) for d in datasets
    ]
    ax.scatter(x, horizon, marker="_", s=900, color="black", zorder=3, label="horizon line")
    ax.set_xticks(x, [DATASET_NAMES.get(d, d) for d in datasets])
    ax.set_ylabel("GT pixel accuracy (%), mean ± std over seeds")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def _matrices(agg: Mapping[str, Any], title: str) -> Figure:
    worlds = _datasets(agg)
    names = [DATASET_NAMES.get(w, w) for w in worlds]
    fig = Figure(figsize=(9.0, 4.2), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, (mode, sub) in zip(
        axes,
        (("none", "without adaptation"), ("adapted", "after short adaptation in the test world")),
        strict=True,
    ):
        m = np.array(
            [
                [
                    100 * (agg[a].get(f"{b}|{mode}") or {}).get("accuracy", {}).get("mean", np.nan)
                    for b in worlds
                ]
                for a in worlds
            ]
        )
        im = ax.imshow(m, cmap=MATRIX_CMAP, vmin=np.nanmin(m) - 1, vmax=np.nanmax(m) + 1)
        for i in range(len(worlds)):
            for j in range(len(worlds)):
                light = m[i, j] > (np.nanmin(m) + np.nanmax(m)) / 2
                ax.text(
                    j,
                    i,
                    f"{m[i, j]:.1f}",
                    ha="center",
                    va="center",
                    fontsize=11,
                    color="black" if light else "white",
                )
        ax.set_xticks(range(len(worlds)), names)
        ax.set_yticks(range(len(worlds)), names)
        ax.set_xlabel("test world")
        ax.set_ylabel("training world")
        ax.set_title(sub, fontsize=10)
        label = _accuracy_label(MATRIX_CMAP, "dark purple", "yellow")
        fig.colorbar(im, ax=ax, label=label, shrink=0.8)
    fig.suptitle(title)
    return fig


def _heatmaps(agg: Mapping[str, Any], title: str) -> Figure:
    datasets = _datasets(agg)
    fig = Figure(figsize=(4.6 * len(datasets), 3.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(datasets)))
    for ax, ds in zip(axes, datasets, strict=True):
        cols = sorted(agg[ds], key=float)
        steps = agg[ds][cols[0]]["steps"]
        m = 100 * np.array([agg[ds][c]["accuracy_curve"] for c in cols])
        im = ax.imshow(
            m,
            aspect="auto",
            origin="lower",
            cmap=HEATMAP_CMAP,
            extent=(steps[0] - 1, steps[-1] + 1, -0.5, len(cols) - 0.5),
        )
        ax.set_yticks(range(len(cols)), [f"{100 * float(c):.0f}%" for c in cols])
        ax.set_xlabel("learning step")
        ax.set_ylabel("share of the training demonstration")
        ax.set_title(DATASET_NAMES.get(ds, ds))
        fig.colorbar(im, ax=ax, label=_accuracy_label(HEATMAP_CMAP, "black", "light yellow"))
    fig.suptitle(title)
    return fig


def _feature_bars(agg: Mapping[str, Any], title: str) -> Figure:
    objective = next(
        (o for o in OBJECTIVES if any(c.endswith(f"|{o}") for d in agg.values() for c in d)),
        "trav",
    )
    cols = {f"{v}|{objective}": v for v in _feature_columns(agg)}
    return _bars(agg, cols, title)


def figure(study: str, agg: Mapping[str, Any], path: Path) -> None:
    """Write the study's figure (bars; 3 x 3 matrices; heatmaps) to ``path``."""
    if study == "methods":
        fig = _bars(agg, METHOD_NAMES, "Learning methods (Tab. II): GT accuracy on unseen views")
    elif study == "objective":
        cols = {k: OBJECTIVE_NAMES[k] for k in OBJECTIVES}
        fig = _bars(agg, cols, "Training objective (Tab. III): GT accuracy on unseen views")
    elif study == "features":
        fig = _feature_bars(agg, "Features (Tab. IV): GT accuracy, first objective studied")
    elif study == "adaptation":
        fig = _matrices(agg, "Scene adaptation (Fig. 9): train in one world, test in each")
    else:
        fig = _heatmaps(agg, "Adaptation speed vs data size (Fig. 10)")
    save_figure(fig, path)
