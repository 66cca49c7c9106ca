"""Per-sample metric records and what ``bag-eval`` writes from them: CSV, Markdown tables, histograms.

Columns (NaN where a metric was not computed): PSNR (dB) / SSIM / LPIPS / silhouette IoU per view
(``front, left, back, right``) and ``all`` (mean of the four); CD, P2S, S2P in centimetres; NC in
percent; alignment: asset vertices inside the body (percent) and the maximum depth (cm).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from bagdata.conventions import VIEW_NAMES
from bagdata.metrics.alignment import AlignmentScores
from bagdata.metrics.image import ImageScores
from bagdata.metrics.shape import REPORT_UNIT, ShapeScores

NAN = math.nan
IMAGE_METRICS = ("psnr", "ssim", "lpips", "iou")
VIEW_COLUMNS = VIEW_NAMES + ("all",)


@dataclass(frozen=True)
class SampleRecord:
    """One method's metrics on one test sample (see the module docstring for units)."""

    method: str
    key: str
    psnr_front: float = NAN
    psnr_left: float = NAN
    psnr_back: float = NAN
    psnr_right: float = NAN
    psnr_all: float = NAN
    ssim_front: float = NAN
    ssim_left: float = NAN
    ssim_back: float = NAN
    ssim_right: float = NAN
    ssim_all: float = NAN
    lpips_front: float = NAN
    lpips_left: float = NAN
    lpips_back: float = NAN
    lpips_right: float = NAN
    lpips_all: float = NAN
    iou_front: float = NAN
    iou_left: float = NAN
    iou_back: float = NAN
    iou_right: float = NAN
    iou_all: float = NAN
    cd_cm: float = NAN
    nc_pct: float = NAN
    p2s_cm: float = NAN
    s2p_cm: float = NAN
    inside_pct: float = NAN
    max_depth_cm: float = NAN
    intersecting_pairs: float = NAN

    @classmethod
    def build(cls, method: str, key: str, image: ImageScores | None = None, shape: ShapeScores | None = None,
              alignment: AlignmentScores | None = None) -> "SampleRecord":
        values: dict[str, float] = {}
        if image is not None:
            for name in IMAGE_METRICS:
                scores = getattr(image, name)
                if scores is None:
                    continue
                for view, value in zip(VIEW_NAMES, scores.values):
                    values[f"{name}_{view}"] = float(value)
                values[f"{name}_all"] = scores.all
        if shape is not None:
            values.update(cd_cm=shape.cd_cm, nc_pct=shape.nc_pct, p2s_cm=shape.p2s_cm, s2p_cm=shape.s2p_cm)
        if alignment is not None:
            values.update(inside_pct=alignment.inside_pct, max_depth_cm=alignment.max_depth_cm,
                          intersecting_pairs=float(alignment.intersecting_pairs))
        return cls(method=method, key=key, **values)


COLUMNS = tuple(f.name for f in fields(SampleRecord))
METRIC_COLUMNS = COLUMNS[2:]


def write_csv(records: Sequence[SampleRecord], path: str | Path, lpips_label: str) -> Path:
    """One row per (method, sample); floats with 6 significant digits, ``nan`` / ``inf`` as text.

    lpips_label: the LPIPS variant, or "not computed"; written in a last column ``lpips_variant``.
    """
    path = Path(path)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS + ("lpips_variant",))
        writer.writeheader()
        for r in records:
            row = {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in asdict(r).items()}
            writer.writerow({**row, "lpips_variant": lpips_label})
    return path


def read_csv(path: str | Path) -> list[SampleRecord]:
    """Inverse of :func:`write_csv` (columns an older file lacks read as NaN)."""
    with Path(path).open(newline="") as fh:
        return [SampleRecord(method=row["method"], key=row["key"],
                             **{k: float(row.get(k) or "nan") for k in METRIC_COLUMNS})
                for row in csv.DictReader(fh)]


@dataclass(frozen=True)
class Summary:
    """Per-method means over samples where a metric was computed, and how many samples that was."""

    method: str
    mean: dict[str, float]
    count: dict[str, int]


def summarize(records: Sequence[SampleRecord]) -> list[Summary]:
    """Group records by method (first-seen order) and average each column over its non-NaN values."""
    methods: dict[str, list[SampleRecord]] = {}
    for r in records:
        methods.setdefault(r.method, []).append(r)
    out = []
    for method, rows in methods.items():
        mean, count = {}, {}
        for col in METRIC_COLUMNS:
            vals = np.array([getattr(r, col) for r in rows], dtype=np.float64)
            vals = vals[~np.isnan(vals)]
            count[col] = int(vals.size)
            mean[col] = float(vals.mean()) if vals.size else NAN
        out.append(Summary(method=method, mean=mean, count=count))
    return out


def _fmt(value: float, digits: int) -> str:
    if math.isnan(value):
        return "-"
    if math.isinf(value):
        return "inf"
    return f"{value:.{digits}f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":-:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def markdown_tables(summaries: Sequence[Summary], lpips_status: str, num_points: int | None) -> str:
    """The paper's Table 1 (shape) and Table 2 (multiview) layouts plus body alignment, in Markdown."""
    pts = f"{num_points:,}" if num_points else "N"
    lines = [
        "# Evaluation",
        "",
        f"Shape metrics: {pts} points sampled uniformly by area on each surface with face normals. "
        f"P2S = mean distance from ground-truth points to the predicted surface; CD = mean of the two "
        f"directions (unsquared); NC = 1/2 (mean |n.n'| from each side), in %. Distances in metres "
        f"reported x100, i.e. in {REPORT_UNIT}.",
        "",
        "Image metrics: RGBA composited on white, values on [0, 1]; PSNR in dB (inf = exact match), "
        "SSIM (Gaussian 11x11, sigma 1.5); IoU = silhouette IoU of the prediction's matte on white "
        "against the ground-truth alpha; Front = view 0, All = mean of the four views. "
        + lpips_status,
        "",
        f"## Table 1: shape generation (CD, P2S in {REPORT_UNIT}; NC in %)",
        "",
    ]
    shape_rows = [s for s in summaries if s.count["cd_cm"]]
    lines += _table(["Method", f"CD ({REPORT_UNIT}) ↓", "NC (%) ↑", f"P2S ({REPORT_UNIT}) ↓", "n"],
                    [[s.method, _fmt(s.mean["cd_cm"], 3), _fmt(s.mean["nc_pct"], 3), _fmt(s.mean["p2s_cm"], 3),
                      str(s.count["cd_cm"])] for s in shape_rows] or [["(no meshes scored)", "-", "-", "-", "0"]])
    lines += ["", "## Table 2: multiview generation", ""]
    image_rows = [s for s in summaries if s.count["psnr_front"]]
    lines += _table(["Method", "PSNR ↑ Front", "PSNR ↑ All", "SSIM ↑ Front", "SSIM ↑ All", "LPIPS ↓ Front",
                     "LPIPS ↓ All", "IoU ↑ Front", "IoU ↑ All", "n (front/all)"],
                    [[s.method, _fmt(s.mean["psnr_front"], 3), _fmt(s.mean["psnr_all"], 3),
                      _fmt(s.mean["ssim_front"], 3), _fmt(s.mean["ssim_all"], 3), _fmt(s.mean["lpips_front"], 4),
                      _fmt(s.mean["lpips_all"], 4), _fmt(s.mean["iou_front"], 3), _fmt(s.mean["iou_all"], 3),
                      f'{s.count["psnr_front"]}/{s.count["psnr_all"]}']
                     for s in image_rows]
                    or [["(no views scored)"] + ["-"] * 8 + ["0"]])
    lines += ["", f"## Body alignment (asset surface area inside the body; deepest surface point in {REPORT_UNIT}; "
              "asset-body triangle pairs that intersect)", ""]
    align_rows = [s for s in summaries if s.count["inside_pct"]]
    lines += _table(["Method", "Inside (% area) ↓", f"Max depth ({REPORT_UNIT}) ↓", "Crossing pairs ↓", "n"],
                    [[s.method, _fmt(s.mean["inside_pct"], 3), _fmt(s.mean["max_depth_cm"], 3),
                      _fmt(s.mean["intersecting_pairs"], 1), str(s.count["inside_pct"])] for s in align_rows]
                    or [["(no meshes scored)", "-", "-", "-", "0"]])
    return "\n".join(lines) + "\n"


#: Histogram panels: column -> axis label.
HISTOGRAMS = {
    "psnr_front": "PSNR front (dB)", "psnr_all": "PSNR all (dB)", "ssim_front": "SSIM front",
    "ssim_all": "SSIM all", "lpips_front": "LPIPS front", "lpips_all": "LPIPS all",
    "iou_front": "silhouette IoU front", "iou_all": "silhouette IoU all",
    "cd_cm": f"CD ({REPORT_UNIT})", "nc_pct": "NC (%)", "p2s_cm": f"P2S ({REPORT_UNIT})",
    "inside_pct": "asset surface inside body (% area)", "max_depth_cm": f"max depth ({REPORT_UNIT})",
    "intersecting_pairs": "asset-body triangle pairs crossing",
}


def write_histograms(records: Sequence[SampleRecord], out_dir: str | Path, bins: int = 20) -> list[Path]:
    """One PNG per metric with finite values: per-sample histograms, one colour per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    methods = list(dict.fromkeys(r.method for r in records))
    written = []
    for col, label in HISTOGRAMS.items():
        series = {m: np.array([getattr(r, col) for r in records if r.method == m], dtype=np.float64)
                  for m in methods}
        series = {m: v[np.isfinite(v)] for m, v in series.items()}
        series = {m: v for m, v in series.items() if v.size}
        if not series:
            continue
        allv = np.concatenate(list(series.values()))
        lo, hi = float(allv.min()), float(allv.max())
        edges = np.linspace(lo, hi if hi > lo else lo + 1e-9, bins + 1)
        fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
        for m, v in series.items():
            ax.hist(v, bins=edges, alpha=0.6, label=f"{m} (n={v.size})")
        ax.set_xlabel(label)
        ax.set_ylabel("samples")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"hist_{col}.png"
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written
