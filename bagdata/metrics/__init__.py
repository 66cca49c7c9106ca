"""Evaluation metrics: image (PSNR, SSIM, LPIPS), shape (CD, NC, P2S) and body alignment.

Units and definitions are stated in the modules: :mod:`.image`, :mod:`.lpips`, :mod:`.shape`,
:mod:`.alignment`; :mod:`.evaluator` and :mod:`.report` build ``bag-eval``'s outputs.
"""

from bagdata.metrics.alignment import AlignmentMetrics, AlignmentScores, alignment_scores
from bagdata.metrics.image import ImageMetrics, ImageScores, SSIMConfig, ViewScores, composite, psnr, ssim
from bagdata.metrics.lpips import LPIPSMetric, LPIPSNet, load_alex, load_alex_shift_tolerant, resolve_weight_file
from bagdata.metrics.shape import MetricMesh, ShapeMetrics, ShapeScores, SurfaceQuery, TriMesh, sample_surface

__all__ = [
    "AlignmentMetrics", "AlignmentScores", "alignment_scores", "ImageMetrics", "ImageScores", "SSIMConfig",
    "ViewScores", "composite", "psnr", "ssim", "LPIPSMetric", "LPIPSNet", "load_alex",
    "load_alex_shift_tolerant", "resolve_weight_file", "ShapeMetrics", "ShapeScores", "SurfaceQuery",
    "MetricMesh", "TriMesh", "sample_surface",
]
