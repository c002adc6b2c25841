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
from harvestbench.data.suites import ak_fuji_source
from harvestbench.perception.pipeline import make_detector, make_segmenter, perceive
from harvestbench.perception.types import iou
from harvestbench.scene import load_scene

WORDS = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "ripe", "apple", "citrus", "fruit"]


@pytest.fixture(scope="module")
def gdino_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_grounding_dino(tmp_path_factory.mktemp("gdino"))


@pytest.fixture(scope="module")
def sam2_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_sam2(tmp_path_factory.mktemp("sam2"))


def build_grounding_dino(root: Path) -> Path:
    """A tiny random-weight GroundingDINO checkpoint and processor saved under `root`; its folder.

    Other tests may import this (`from test_perception_models import build_grounding_dino`)."""
    from transformers import (
        BertConfig,
        BertTokenizerFast,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoImageProcessor,
        GroundingDinoProcessor,
        SwinConfig,
    )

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


def build_sam2(root: Path) -> Path:
    """A tiny random-weight SAM2 checkpoint with its preprocessor_config.json under `root`; its folder."""
    from transformers import (
        Sam2Config,
        Sam2HieraDetConfig,
        Sam2MaskDecoderConfig,
        Sam2Model,
        Sam2PromptEncoderConfig,
        Sam2VisionConfig,
    )

    root = root / "w"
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


@pytest.mark.real_data
def test_grounding_dino_and_sam2_on_a_real_scene(gdino_dir: Path, sam2_dir: Path, tmp_path: Path) -> None:
    (folder, *_rest) = import_ak_fuji(ak_fuji_source(), tmp_path)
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


CLIP_WORDS = ["!", "<|startoftext|>", "<|endoftext|>", "ripe</w>", "apple</w>", "citrus</w>", "fruit</w>"]
CLIP_WORDS += [c for c in "abcdefghijklmnopqrstuvwxyz"] + [c + "</w>" for c in "abcdefghijklmnopqrstuvwxyz"]


def _owl_dir(root: Path, kind: str) -> Path:
    """A tiny OWLv2 or OWL-ViT checkpoint with a CLIP tokenizer, saved like a real one."""
    from transformers import (
        CLIPTokenizer,
        Owlv2Config,
        Owlv2ForObjectDetection,
        Owlv2ImageProcessorPil,
        Owlv2Processor,
        OwlViTConfig,
        OwlViTForObjectDetection,
        OwlViTImageProcessorPil,
        OwlViTProcessor,
    )

    (root / "vocab.json").write_text(json.dumps({w: i for i, w in enumerate(CLIP_WORDS)}))
    (root / "merges.txt").write_text("#version: 0.2\n")
    tokenizer = CLIPTokenizer(str(root / "vocab.json"), str(root / "merges.txt"))
    text = dict(
        vocab_size=len(CLIP_WORDS), hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
        max_position_embeddings=16, bos_token_id=1, eos_token_id=2, pad_token_id=2,
    )  # fmt: skip
    vision = dict(
        hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64, image_size=64, patch_size=16
    )
    torch.manual_seed(0)
    out = root / kind
    size = {"height": 64, "width": 64}
    if kind == "owlv2":
        Owlv2ForObjectDetection(Owlv2Config(text_config=text, vision_config=vision, projection_dim=32)).save_pretrained(
            out
        )
        Owlv2Processor(image_processor=Owlv2ImageProcessorPil(size=size), tokenizer=tokenizer).save_pretrained(out)
    else:
        OwlViTForObjectDetection(
            OwlViTConfig(text_config=text, vision_config=vision, projection_dim=32)
        ).save_pretrained(out)
        ip = OwlViTImageProcessorPil(size=size, crop_size=size)
        OwlViTProcessor(image_processor=ip, tokenizer=tokenizer).save_pretrained(out)
    return out


@pytest.mark.real_data
@pytest.mark.parametrize("kind", ["owlv2", "owlvit"])
def test_owl_checkpoints_load_and_detect_on_a_real_scene(kind: str, tmp_path: Path) -> None:
    weights = _owl_dir(tmp_path, kind)
    (folder, *_rest) = import_ak_fuji(ak_fuji_source(), tmp_path / "ak")
    scene = load_scene(folder)
    detector = make_detector(kind, scene, str(weights), box_threshold=0.05, nms_iou=0.5)
    assert type(detector.model).__name__.lower().startswith(kind)  # type: ignore[attr-defined]
    result = perceive(scene, detector, make_segmenter("box"))
    assert result.detections, "16 random queries, some above 0.05"
    for i, d in enumerate(result.detections):
        x0, y0, x1, y1 = d.bbox
        assert 0 <= x0 <= x1 <= 1919 and 0 <= y0 <= y1 <= 1079 and d.score >= 0.05
        for other in result.detections[i + 1 :]:
            assert iou(d.bbox, other.bbox) <= 0.5
    # a generic name loads the same checkpoint: the checkpoint's config picks the class
    generic = make_detector("open-vocab", scene, str(weights), box_threshold=0.05)
    assert type(generic.model) is type(detector.model)  # type: ignore[attr-defined]


@pytest.mark.real_data
def test_traditional_row_with_grounding_dino_and_sam2(gdino_dir: Path, sam2_dir: Path, tmp_path: Path) -> None:
    from harvestbench.perception.config import PerceptionConfig
    from harvestbench.perception.traditional import plan_traditional
    from harvestbench.robot import RobotConfig

    (folder, *_rest) = import_ak_fuji(ak_fuji_source(), tmp_path)
    scene = load_scene(folder)
    cfg = PerceptionConfig.model_validate(
        {"detector": "grounding-dino", "segmenter": "sam2", "weights": str(gdino_dir),
         "sam2_weights": str(sam2_dir), "box_threshold": 0.05}
    )  # fmt: skip
    cfg.check()
    assert cfg.label == "Traditional (GroundingDINO + SAM2)"
    planned, perceived = plan_traditional(scene, RobotConfig(num_arms=3), 1.0, cfg)
    assert perceived.detections and all(d.mask is not None for d in perceived.detections)
    assert planned is not None
