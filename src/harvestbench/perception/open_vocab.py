"""Open-vocabulary detection through Hugging Face transformers: any zero-shot object-detection
checkpoint saved with `save_pretrained` (GroundingDINO, OWLv2, OWL-ViT), text-queried boxes, then
NMS (paper: IoU 0.789, confidence 0.3).

The checkpoint's own config picks the model class (`AutoModelForZeroShotObjectDetection`) and
processor (`AutoProcessor`); the two post-processing conventions of transformers are handled
here: GroundingDINO-style (a text prompt "ripe apple.", token-level `text_threshold`) and
OWL-style (a list of text queries per image).
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from harvestbench.perception.types import Detection, nms
from harvestbench.perception.weights import load_pretrained, require_torch

# Detector name -> default checkpoint id (used only when no --weights is given; never downloaded).
DEFAULT_MODELS = {
    "grounding-dino": "IDEA-Research/grounding-dino-tiny",
    "owlv2": "google/owlv2-base-patch16-ensemble",
    "owlvit": "google/owlvit-base-patch32",
    "open-vocab": "IDEA-Research/grounding-dino-tiny",
}
LABELS = {
    "grounding-dino": "GroundingDINO",
    "owlv2": "OWLv2",
    "owlvit": "OWL-ViT",
    "open-vocab": "open-vocabulary detector",
}


class OpenVocabDetector:
    """Text-queried boxes from a zero-shot object-detection checkpoint."""

    name = "open-vocab"

    def __init__(
        self,
        model: Any,
        processor: Any,
        box_threshold: float = 0.3,
        text_threshold: float = 0.25,
        nms_iou: float = 0.789,
        queries: dict[str, str] | None = None,
    ) -> None:
        self.model = model.eval()
        self.processor = processor
        self.box_threshold = box_threshold
        self.text_threshold = text_threshold
        self.nms_iou = nms_iou
        self.queries = dict(queries or {})  # overrides of the crop table's queries
        post = getattr(processor, "post_process_grounded_object_detection", None)
        self.grounded = post is not None and "input_ids" in inspect.signature(post).parameters
        self.architecture = type(model).__name__

    @classmethod
    def load(
        cls, weights: str | None = None, model_id: str | None = None, name: str = "open-vocab", **options: Any
    ) -> OpenVocabDetector:
        require_torch()
        from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor

        default = model_id or DEFAULT_MODELS.get(name, DEFAULT_MODELS["open-vocab"])
        what = LABELS.get(name, name)
        model = load_pretrained(AutoModelForZeroShotObjectDetection, weights, default, what)
        processor = load_pretrained(AutoProcessor, weights, default, f"{what} processor")
        det = cls(model, processor, **options)
        det.name = name
        return det

    def query(self, crop: str) -> str:
        from harvestbench.crops import crop_profile

        return self.queries.get(crop) or crop_profile(crop).query

    def detect(self, rgb: np.ndarray, crop: str, depth: np.ndarray | None = None) -> list[Detection]:
        import torch

        h, w = rgb.shape[:2]
        text = self.query(crop)
        if self.grounded:
            inputs = self.processor(images=rgb, text=text, return_tensors="pt")
        else:
            inputs = self.processor(images=rgb, text=[[text.rstrip(". ")]], return_tensors="pt")
        with torch.inference_mode():
            outputs = self.model(**inputs)
        if self.grounded:
            result = self.processor.post_process_grounded_object_detection(
                outputs,
                inputs["input_ids"],
                threshold=self.box_threshold,
                text_threshold=self.text_threshold,
                target_sizes=[(h, w)],
            )[0]
        else:
            result = self.processor.post_process_grounded_object_detection(
                outputs, threshold=self.box_threshold, target_sizes=[(h, w)]
            )[0]
        boxes = result["boxes"].detach().cpu().numpy().astype(np.float64).reshape(-1, 4)
        scores = result["scores"].detach().cpu().numpy().astype(np.float64).reshape(-1)
        if boxes.size == 0:
            return []
        boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, w - 1)
        boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, h - 1)
        ok = (
            np.isfinite(boxes).all(axis=1)
            & np.isfinite(scores)
            & (boxes[:, 2] >= boxes[:, 0])
            & (boxes[:, 3] >= boxes[:, 1])
        )
        boxes, scores = boxes[ok], scores[ok]
        keep = [i for i in nms(boxes, scores, self.nms_iou) if scores[i] >= self.box_threshold]
        return [Detection(tuple(float(c) for c in boxes[i]), float(scores[i])) for i in keep]  # type: ignore[arg-type]
