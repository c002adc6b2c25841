"""The Traditional pipeline's parts, as a run config chooses them (`perception:` in a study YAML)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from harvestbench.perception.pipeline import DEFAULT_DETECTOR, DETECTORS, SEGMENTERS


class PerceptionConfig(BaseModel):
    """Detector, segmenter, their weight folders and the open-vocabulary thresholds.

    `weights` is the detector's folder (saved by `save_pretrained`) or a model id in the local
    Hugging Face cache; `sam2_weights` the segmenter's. The thresholds are the paper's defaults
    and apply to the open-vocabulary detectors only.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    detector: str = DEFAULT_DETECTOR
    segmenter: str = "box"
    weights: str | None = None
    sam2_weights: str | None = None
    box_threshold: float = Field(default=0.3, ge=0, le=1)
    text_threshold: float = Field(default=0.25, ge=0, le=1)
    nms_iou: float = Field(default=0.789, gt=0, le=1)

    @model_validator(mode="after")
    def _known(self) -> PerceptionConfig:
        DETECTORS.known(self.detector)
        SEGMENTERS.known(self.segmenter)
        if self.weights is not None and not DETECTORS[self.detector].weights:
            raise ValueError(f"detector {self.detector!r} takes no weights (weights: {self.weights})")
        if self.sam2_weights is not None and not SEGMENTERS[self.segmenter].weights:
            raise ValueError(f"sam2_weights is set but the segmenter is {self.segmenter!r}")
        return self

    @property
    def label(self) -> str:
        """The table row name, e.g. "Traditional (GroundingDINO + SAM2)", "Traditional (shape + depth + box)"."""
        det, seg = DETECTORS.get(self.detector), SEGMENTERS.get(self.segmenter)
        return f"Traditional ({det.label if det else self.detector} + {seg.label if seg else self.segmenter})"

    @property
    def key(self) -> str:
        """A short stable name for sample keys and file names, e.g. "grounding-dino+sam2"."""
        return f"{self.detector}+{self.segmenter}"

    def detector_options(self) -> dict[str, Any]:
        if not DETECTORS[self.detector].weights:
            return {}
        return {"box_threshold": self.box_threshold, "text_threshold": self.text_threshold, "nms_iou": self.nms_iou}

    def check(self) -> None:
        """Raise ValueError (one line) when a needed weight folder or model is missing; loads nothing."""
        from harvestbench.perception.open_vocab import DEFAULT_MODELS
        from harvestbench.perception.sam2 import DEFAULT_MODEL as SAM2_DEFAULT
        from harvestbench.perception.weights import missing_weights

        needs = []
        det, seg = DETECTORS[self.detector], SEGMENTERS[self.segmenter]
        if det.weights and (source := self.weights or DEFAULT_MODELS.get(self.detector)) is not None:
            needs.append((source, "weights", det.label))
        if seg.weights and (source := self.sam2_weights or (SAM2_DEFAULT if self.segmenter == "sam2" else None)):
            needs.append((source, "sam2_weights", seg.label))
        for source, field, what in needs:
            reason = missing_weights(source, f"perception.{field}", what)
            if reason is not None:
                raise ValueError(f"{self.label}: {reason}")

    def record(self) -> dict[str, Any]:
        """What every record of this pipeline stores (JSON)."""
        return {"label": self.label, **self.model_dump()}
