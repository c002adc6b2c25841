"""SAM2 through Hugging Face transformers: one mask per box prompt.

Pre- and post-processing are done here with the numbers from the checkpoint's own
`preprocessor_config.json` (square resize to the model's input size, rescale, mean/std
normalisation; box coordinates scaled the same way; low-resolution mask logits upsampled to
the image and thresholded at 0): transformers' `Sam2ImageProcessor` needs torchvision, which
has no build beside the CPU torch this project pins.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from harvestbench.perception.types import Detection, box_slices
from harvestbench.perception.weights import load_pretrained, require_torch

DEFAULT_MODEL = "facebook/sam2.1-hiera-tiny"
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class Sam2Segmenter:
    name = "sam2"

    def __init__(self, model: Any, preprocess: dict[str, Any] | None = None, batch: int = 16) -> None:
        self.model = model.eval()
        pre = preprocess or {}
        size = pre.get("size") or {}
        self.size = int(size.get("height", size.get("longest_edge", 1024)))
        self.mean = np.array(pre.get("image_mean", IMAGENET_MEAN), np.float32)
        self.std = np.array(pre.get("image_std", IMAGENET_STD), np.float32)
        self.scale = float(pre.get("rescale_factor", 1 / 255))
        self.batch = batch

    @classmethod
    def load(cls, weights: str | None = None, model_id: str = DEFAULT_MODEL) -> Sam2Segmenter:
        require_torch()
        from transformers import Sam2Model

        model = load_pretrained(Sam2Model, weights, model_id, "SAM2", flag="--sam2-weights")
        return cls(model, _preprocessor_config(weights or model_id))

    def segment(self, rgb: np.ndarray, crop: str, detections: list[Detection]) -> list[Detection]:
        import cv2
        import torch

        if not detections:
            return []
        h, w = rgb.shape[:2]
        s = self.size
        img = cv2.resize(rgb, (s, s), interpolation=cv2.INTER_LINEAR).astype(np.float32) * self.scale
        img = (img - self.mean) / self.std
        pixels = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None]
        fx, fy = s / w, s / h
        out = []
        with torch.inference_mode():
            emb = self.model.get_image_embeddings(pixels)
            for k in range(0, len(detections), self.batch):
                chunk = detections[k : k + self.batch]
                boxes = torch.tensor(
                    [[[d.bbox[0] * fx, d.bbox[1] * fy, d.bbox[2] * fx, d.bbox[3] * fy] for d in chunk]]
                )
                res = self.model(image_embeddings=emb, input_boxes=boxes, multimask_output=False)
                logits = res.pred_masks[0, :, 0].float()  # (n, h', w')
                full = torch.nn.functional.interpolate(logits[None], size=(h, w), mode="bilinear")[0]
                for det, m in zip(chunk, full, strict=True):
                    rows, cols = box_slices(det.bbox, rgb.shape)
                    mask = (m[rows, cols] > 0).cpu().numpy()
                    out.append(Detection(det.bbox, det.score, mask=mask))
        return out


def _preprocessor_config(source: str) -> dict[str, Any]:
    """The checkpoint's preprocessor_config.json (a folder, or the Hugging Face cache)."""
    path = Path(source) / "preprocessor_config.json"
    if not path.is_file():
        try:
            from huggingface_hub import try_to_load_from_cache

            cached = try_to_load_from_cache(source, "preprocessor_config.json")
            path = Path(cached) if isinstance(cached, str) else path
        except ImportError:
            pass
    if not path.is_file():
        return {}
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data
