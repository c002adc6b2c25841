"""The images a model sees: the RGB image and, optionally, a colourised depth image.

Each provider states its limits (long edge in pixels, bytes per image); an image is sent as
PNG when it fits, else as JPEG (quality 92), else downscaled until it fits. The exact bytes
sent are hashed into the cache key and the records.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestbench.vlm.types import ImagePart


@dataclass(frozen=True)
class ImageLimits:
    max_long_edge: int = 2048
    max_bytes: int = 5 * 1024 * 1024


def colorize_depth(depth_m: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """RGB uint8: depth lo..hi metres from blue to red (JET); black where there is no reading."""
    import cv2

    valid = np.isfinite(depth_m) & (depth_m > 0)
    scaled = np.clip((np.nan_to_num(depth_m, nan=lo) - lo) / (hi - lo), 0.0, 1.0)
    bgr = cv2.applyColorMap((scaled * 255.0).astype(np.uint8), cv2.COLORMAP_JET)
    bgr[~valid] = 0
    out: np.ndarray = np.ascontiguousarray(bgr[:, :, ::-1])
    return out


def encode_image(rgb: np.ndarray, limits: ImageLimits, role: str = "rgb") -> ImagePart:
    """Encode within the limits: PNG if it fits, else JPEG, else downscaled JPEG."""
    import cv2

    img = rgb
    h, w = img.shape[:2]
    scale = min(1.0, limits.max_long_edge / max(h, w))
    if scale < 1.0:
        img = cv2.resize(img, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    bgr = np.ascontiguousarray(img[:, :, ::-1])
    while True:
        ok, buf = cv2.imencode(".png", bgr)
        if ok and len(buf) <= limits.max_bytes:
            return ImagePart(buf.tobytes(), "image/png", bgr.shape[1], bgr.shape[0], role)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 92])
        if ok and len(buf) <= limits.max_bytes:
            return ImagePart(buf.tobytes(), "image/jpeg", bgr.shape[1], bgr.shape[0], role)
        bgr = cv2.resize(
            bgr, (max(1, bgr.shape[1] * 3 // 4), max(1, bgr.shape[0] * 3 // 4)), interpolation=cv2.INTER_AREA
        )
