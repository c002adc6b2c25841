"""GroundingDINO through Hugging Face transformers: text-queried boxes, then NMS (paper: IoU 0.789,
confidence 0.3)."""

from __future__ import annotations

from typing import Any

import numpy as np

from harvestbench.perception.types import Detection, nms
from harvestbench.perception.weights import load_pretrained, require_torch

DEFAULT_MODEL = "IDEA-Research/grounding-dino-tiny"
QUERIES = {"apple": "ripe apple.", "citrus": "ripe citrus fruit."}


class GroundingDinoDetector:
    name = "grounding-dino"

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
        self.queries = {**QUERIES, **(queries or {})}

    @classmethod
    def load(cls, weights: str | None = None, model_id: str = DEFAULT_MODEL, **options: Any) -> GroundingDinoDetector:
        require_torch()
        from transformers import AutoProcessor, GroundingDinoForObjectDetection

        model = load_pretrained(GroundingDinoForObjectDetection, weights, model_id, "GroundingDINO")
        processor = load_pretrained(AutoProcessor, weights, model_id, "GroundingDINO processor")
        return cls(model, processor, **options)

    def query(self, crop: str) -> str:
        return self.queries.get(crop, f"ripe {crop}.")

    def detect(self, rgb: np.ndarray, crop: str) -> list[Detection]:
        import torch

        h, w = rgb.shape[:2]
        inputs = self.processor(images=rgb, text=self.query(crop), return_tensors="pt")
        with torch.inference_mode():
            outputs = self.model(**inputs)
        result = self.processor.post_process_grounded_object_detection(
            outputs,
            inputs["input_ids"],
            threshold=self.box_threshold,
            text_threshold=self.text_threshold,
            target_sizes=[(h, w)],
        )[0]
        boxes = result["boxes"].detach().cpu().numpy().astype(np.float64).reshape(-1, 4)
        scores = result["scores"].detach().cpu().numpy().astype(np.float64).reshape(-1)
        if boxes.size == 0:
            return []
        boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, w - 1)
        boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, h - 1)
        keep = [i for i in nms(boxes, scores, self.nms_iou) if scores[i] >= self.box_threshold]
        return [Detection(tuple(float(c) for c in boxes[i]), float(scores[i])) for i in keep]  # type: ignore[arg-type]
