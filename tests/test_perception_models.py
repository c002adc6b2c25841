"""GroundingDINO and SAM2 through transformers: small random-weight models, saved to a folder and
loaded back by the real loading code, run on a real image through processor -> model ->
post-processing -> lifting."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch  # the perception extra; `make test` installs it (torch 2.13.0, CPU)

from harvestbench.data.akfuji import import_ak_fuji
from harvestbench.data.suites import shared_ak_fuji
from harvestbench.perception.pipeline import make_detector, make_segmenter, perceive
from harvestbench.perception.types import iou
from harvestbench.scene import load_scene

WORDS = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "ripe", "apple", "citrus", "fruit"]


@pytest.fixture(scope="module")
def gdino_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from transformers import (
        BertConfig,
        BertTokenizerFast,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoImageProcessor,
        GroundingDinoProcessor,
        SwinConfig,
    )

    root = tmp_path_factory.mktemp("gdino")
    (root / "vocab.txt").write_text("\n".join(WORDS) + "\n")
    torch.manual_seed(0)
    cfg = GroundingDinoConfig(
        backbone_config=SwinConfig(
            embed_dim=16, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=4,
            out_features=["stage2", "stage3", "stage4"], image_size=192,
        ),
        text_config=BertConfig(
            vocab_size=len(WORDS), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
            intermediate_size=64, max_position_embeddings=64,
        ),
        d_model=32, encoder_layers=1, decoder_layers=2, encoder_ffn_dim=64, decoder_ffn_dim=64,
        encoder_attention_heads=2, decoder_attention_heads=2, num_queries=40,
        encoder_n_points=2, decoder_n_points=2, max_text_len=32,
    )  # fmt: skip
    GroundingDinoForObjectDetection(cfg).save_pretrained(root / "w")
    processor = GroundingDinoProcessor(
        image_processor=GroundingDinoImageProcessor(size={"shortest_edge": 128, "longest_edge": 192}),
        tokenizer=BertTokenizerFast(vocab_file=str(root / "vocab.txt")),
    )
    processor.save_pretrained(root / "w")
    return root / "w"


@pytest.fixture(scope="module")
def sam2_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from transformers import (
        Sam2Config,
        Sam2HieraDetConfig,
        Sam2MaskDecoderConfig,
        Sam2Model,
        Sam2PromptEncoderConfig,
        Sam2VisionConfig,
    )

    root = tmp_path_factory.mktemp("sam2") / "w"
    torch.manual_seed(0)
    backbone = Sam2HieraDetConfig(
        hidden_size=16, num_attention_heads=1, blocks_per_stage=[1, 1, 1, 1], embed_dim_per_stage=[16, 32, 64, 128],
        num_attention_heads_per_stage=[1, 1, 1, 1], window_size_per_stage=[8, 4, 14, 7], global_attention_blocks=[],
    )  # fmt: skip
    cfg = Sam2Config(
        vision_config=Sam2VisionConfig(
            backbone_config=backbone, backbone_channel_list=[128, 64, 32, 16], fpn_hidden_size=32
        ),
        prompt_encoder_config=Sam2PromptEncoderConfig(hidden_size=32),
        mask_decoder_config=Sam2MaskDecoderConfig(
            hidden_size=32, mlp_dim=64, num_attention_heads=2, iou_head_hidden_dim=32
        ),
    )
    Sam2Model(cfg).save_pretrained(root)
    pre = {
        "size": {"height": 1024, "width": 1024},
        "image_mean": [0.485, 0.456, 0.406],
        "image_std": [0.229, 0.224, 0.225],
    }
    (root / "preprocessor_config.json").write_text(json.dumps({**pre, "rescale_factor": 1 / 255}))
    return root


def test_grounding_dino_and_sam2_on_a_real_scene(gdino_dir: Path, sam2_dir: Path, tmp_path: Path) -> None:
    ak = shared_ak_fuji()
    assert ak is not None
    (folder, *_rest) = import_ak_fuji(ak, tmp_path)
    scene = load_scene(folder)
    detector = make_detector("grounding-dino", scene, str(gdino_dir), box_threshold=0.05)
    assert detector.query("apple") == "ripe apple."  # type: ignore[attr-defined]
    segmenter = make_segmenter("sam2", str(sam2_dir))
    result = perceive(scene, detector, segmenter)
    dets = result.detections
    assert dets, "a random model still scores some of its 40 queries above 0.05"
    h, w = scene.camera.height, scene.camera.width
    for i, d in enumerate(dets):
        x0, y0, x1, y1 = d.bbox
        assert 0 <= x0 <= x1 <= w - 1 and 0 <= y0 <= y1 <= h - 1
        assert 0.05 <= d.score <= 1.0
        assert d.mask is not None and d.mask.dtype == bool
        assert d.mask.shape == (int(np.ceil(y1)) - int(np.floor(y0)) + 1, int(np.ceil(x1)) - int(np.floor(x0)) + 1)
        assert (d.center is None) == (d.dropped is not None)
        if d.center is not None:
            assert all(np.isfinite(d.center)) and 0.25 <= d.center[1] <= 6.2
        for other in dets[i + 1 :]:
            assert iou(d.bbox, other.bbox) <= 0.789  # the paper's NMS threshold held
    assert result.stats.lifted + sum(result.stats.dropped.values()) == len(dets)
    assert [d.score for d in dets] == sorted((d.score for d in dets), reverse=True)
