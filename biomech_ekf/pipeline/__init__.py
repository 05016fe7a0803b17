"""Time alignment, filter and inverse dynamics composed into the one pipeline object."""

from biomech_ekf.pipeline.pipeline import FilterState, Pipeline, PipelineConfig, PipelineStats, Variant

__all__ = ["FilterState", "Pipeline", "PipelineConfig", "PipelineStats", "Variant"]
