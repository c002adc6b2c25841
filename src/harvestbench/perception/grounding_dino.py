"""GroundingDINO through Hugging Face transformers (the paper's detector): the open-vocabulary
detector of `open_vocab.py` with GroundingDINO's default checkpoint."""

from __future__ import annotations

from typing import Any

from harvestbench.perception.open_vocab import DEFAULT_MODELS, OpenVocabDetector

DEFAULT_MODEL = DEFAULT_MODELS["grounding-dino"]
__all__ = ["DEFAULT_MODEL", "GroundingDinoDetector"]


class GroundingDinoDetector(OpenVocabDetector):
    name = "grounding-dino"

    @classmethod
    def load(  # type: ignore[override]
        cls, weights: str | None = None, model_id: str = DEFAULT_MODEL, **options: Any
    ) -> OpenVocabDetector:
        return OpenVocabDetector.load(weights, model_id, name="grounding-dino", **options)
