"""The whole system's configuration: one dataclass composing every module's settings.

YAML files in ``static_configs/`` fill it (``base:`` inheritance, unknown keys are errors
that name the key and file); the resolved config is written next to every run.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

from gs4.config import load_config, with_overrides
from gs4.errors import ConfigError
from gs4.models.inference import InferenceConfig, MissingDepth, check_inference_settings
from gs4.models.tokens import STAGES
from gs4.slam.baseline import BaselineMapperConfig
from gs4.slam.mapper import MapperConfig
from gs4.slam.optimiser import OptimiserConfig
from gs4.slam.tracking import TrackerConfig

DEFAULT_CONFIG = "base.yaml"

__all__ = ["STAGES", "SystemConfig", "PredictorRunConfig", "RefinerRunConfig", "DataConfig", "EvalConfig", "check_stage", "load_system_config"]


@dataclass
class PredictorRunConfig:
    """The predictor of a run, and its inference settings (:class:`gs4.models.InferenceConfig`):
    each one left null keeps the checkpoint's value."""

    #: ``learned``: the Gaussian Prediction Model; ``backprojection``: one isotropic Gaussian
    #: per token at its back-projected pixel (no network).
    kind: Literal["learned", "backprojection"] = "learned"
    #: Checkpoint path; empty = the shipped checkpoint.
    checkpoint: str = ""
    #: What runs the backbones' convolutions at inference (``Predictor.set_runtime``): ``auto``
    #: (ONNX Runtime on CPU when installed, else torch), ``torch`` or ``onnxruntime``.
    runtime: Literal["auto", "torch", "onnxruntime"] = "auto"
    #: Class logits from a second pass at this fraction of the frame size (1 = one pass).
    #: Setting it replaces the checkpoint's ``semantic_width`` too.
    semantic_scale: float | None = None
    #: ... or at this width in pixels, whatever the frame size (0 = use the factor).
    semantic_width: int | None = None
    #: Stages (3, 4) whose class logits are the stage-2 ones pooled over each cell.
    semantic_from_stage2: list[int] | None = None
    #: Added to the class logits, one value per class ([] = nothing).
    class_logit_bias: list[float] | None = None
    #: A class that is the top class of fewer than this fraction of a frame's Gaussians is
    #: ranked last in that frame (0 = off).
    min_class_fraction: float | None = None
    #: Cells without valid depth: ``drop`` or ``far``, and the depth of the ``far`` Gaussians in metres.
    missing_depth: MissingDepth | None = None
    far_depth_m: float | None = None

    def __post_init__(self) -> None:
        check_inference_settings(self._overrides(), "predictor")
        if self.semantic_scale is not None and self.semantic_width:
            raise ConfigError("predictor.semantic_scale and predictor.semantic_width: set one of them, not both")

    def _overrides(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(InferenceConfig) if getattr(self, f.name) is not None}

    def apply(self, inference: InferenceConfig) -> InferenceConfig:
        """A loaded model's inference settings with the ones set here in place of its own."""
        overrides = self._overrides()
        if self.semantic_scale is not None and self.semantic_width is None:
            overrides["semantic_width"] = 0
        return replace(inference, **overrides)


@dataclass
class RefinerRunConfig:
    #: Checkpoint path; empty = the shipped checkpoint.
    checkpoint: str = ""


@dataclass
class DataConfig:
    """Which frames of a sequence a run takes, and at what resolution."""

    #: Processing resolution (frames are resized, intrinsics scaled); None = the sequence's own.
    width: int | None = 320
    height: int | None = 240
    #: Process at most this many frames (0 = all) ...
    frames: int = 0
    #: ... taking every ``stride``-th frame.
    stride: int = 1

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ConfigError(f"data.{name}: expected a size in pixels >= 1 or null (the sequence's own), got {value}")
        if self.frames < 0:
            raise ConfigError(f"data.frames: expected >= 0 (0 = all), got {self.frames}")
        if self.stride < 1:
            raise ConfigError(f"data.stride: expected >= 1, got {self.stride}")


@dataclass
class EvalConfig:
    """How a run is evaluated (the paper's protocol: rendering metrics on every 5th frame)."""

    #: Evaluate rendering on every ``every``-th frame.
    every: int = 5
    #: Evaluate while running too, for the viewer's status panel (``gs4 run`` turns it off and
    #: evaluates after the run, so that its FPS measures the SLAM alone).
    live: bool = True
    #: Reconstruction metrics and 3D mIoU against ground-truth geometry where the data has it.
    reconstruction: bool = True

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ConfigError(f"eval.every: expected >= 1, got {self.every}")


def check_stage(stage: object, key: str = "stage") -> int:
    """``stage`` as an int when it is one of :data:`STAGES`, else a ConfigError naming ``key``."""
    if isinstance(stage, bool) or stage not in STAGES:
        raise ConfigError(f"{key}: expected one of {', '.join(map(str, STAGES))} (2 = H/8 tokens, 3 = H/16, 4 = H/32), got {stage!r}")
    return int(stage)  # type: ignore[call-overload]


@dataclass
class SystemConfig:
    """Everything a SLAM run needs, one section per module."""

    device: str = "cpu"
    num_threads: int = 2
    #: Prediction stage: 2 = H/8 tokens, 3 = H/16, 4 = H/32.
    stage: int = 2
    #: ``gs4``: prediction + covisibility insertion + refinement; ``baseline``: per-scene optimisation (SplaTAM style).
    mapper: Literal["gs4", "baseline"] = "gs4"
    #: Run the Gaussian Refinement Network on the visible and the new Gaussians of each frame.
    refine: bool = False
    #: Frames the predictor runs on: ``keyframes`` (once the tracker made the frame one; what
    #: the frames between two keyframes see first waits for the next keyframe) or
    #: ``every_frame`` (while the tracker registers the frame). Either way the mapper inserts
    #: only where the map does not cover the frame, which between keyframes is a sliver.
    predict_on: Literal["every_frame", "keyframes"] = "keyframes"
    #: Predict, render and evaluate class labels (False: class logits are zero).
    semantics: bool = True
    #: Give each mapped frame an exposure (gain and bias per channel) relative to the map's
    #: colours, measured when it is mapped and optimised with the map; renders for a frame go
    #: through it (:mod:`gs4.slam.exposure`). False: every frame as recorded at one exposure.
    exposure: bool = True
    #: Passes of the optimisation when the sequence ends (``SLAMSystem.finish``): each pass
    #: goes over every stored keyframe and the last frame, the least recently optimised first,
    #: in runs over groups of ``final_optimise_views_per_step`` of them (0:
    #: ``optimiser.views_per_step``) of ``final_optimise_steps`` steps each, whatever
    #: ``optimiser.iterations`` is: a pass costs the same per keyframe at any sequence length.
    #: Its time counts in the FPS. 0: no final optimisation.
    final_optimise_passes: int = 4
    final_optimise_steps: int = 1
    final_optimise_views_per_step: int = 0
    predictor: PredictorRunConfig = field(default_factory=PredictorRunConfig)
    refiner: RefinerRunConfig = field(default_factory=RefinerRunConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    mapping: MapperConfig = field(default_factory=MapperConfig)
    optimiser: OptimiserConfig = field(default_factory=OptimiserConfig)
    baseline: BaselineMapperConfig = field(default_factory=BaselineMapperConfig)
    data: DataConfig = field(default_factory=DataConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        check_stage(self.stage)
        if self.num_threads < 1:
            raise ConfigError(f"num_threads: expected >= 1, got {self.num_threads}")
        if self.final_optimise_passes < 0:
            raise ConfigError(f"final_optimise_passes: expected >= 0 (0 = off), got {self.final_optimise_passes}")
        if self.final_optimise_steps < 1:
            raise ConfigError(f"final_optimise_steps: expected >= 1 (optimiser steps per final run), got {self.final_optimise_steps}")
        if self.final_optimise_views_per_step < 0:
            raise ConfigError(f"final_optimise_views_per_step: expected >= 0 (frames per final run; 0 = optimiser.views_per_step), got {self.final_optimise_views_per_step}")


def load_system_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> SystemConfig:
    """The system config from a YAML file (default ``static_configs/base.yaml``) with dotted overrides."""
    cfg = load_config(path if path is not None else DEFAULT_CONFIG, SystemConfig)
    if overrides:
        cfg = with_overrides(cfg, overrides)
    return cfg
