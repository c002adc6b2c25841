"""Tiny random-weight vision-language models of real `transformers` classes, built from small
configs with their real processors and saved by `save_pretrained` into a folder: nothing is
downloaded. The tokenizer is a byte-level BPE trained here on the benchmark's own prompt (so
every text is covered), wrapped in `PreTrainedTokenizerFast`, with a chat template of its own.

- `llava`: `LlavaForConditionalGeneration` (a CLIP vision tower, a Llama text model) with
  `LlavaProcessor` and a `CLIPImageProcessor` (4 image tokens per image);
- `idefics3`: `Idefics3ForConditionalGeneration` (the SmolVLM family) with `Idefics3Processor`
  and its image processor, without image splitting (4 image tokens per image)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

ARCHITECTURES = ("llava", "idefics3")
END = {"llava": "</s>", "idefics3": "<end_of_utterance>"}
SPECIAL = ["<pad>", "<s>", "</s>", "<image>", "<fake_token_around_image>", "<global-img>", "<end_of_utterance>",
           "<|user|>", "<|assistant|>"]  # fmt: skip


def chat_template(end: str) -> str:
    return (
        "{% for m in messages %}<|{{ m['role'] }}|>{% if m['content'] is string %}{{ m['content'] }}{% else %}"
        "{% for c in m['content'] %}{% if c['type'] == 'image' %}<image>{% elif c['type'] == 'text' %}"
        "{{ c['text'] }}{% endif %}{% endfor %}{% endif %}" + end + "{% endfor %}"
        "{% if add_generation_prompt %}<|assistant|>{% endif %}"
    )


def _corpus() -> list[str]:
    """The prompts a run sends (every variant, both crops), so the BPE covers them compactly."""
    from harvestbench.vlm.prompt import PromptSpec, render_text

    out = []
    for crop in ("apple", "citrus"):
        for arms in (2, 3, 4):
            for variant in ("V1", "V2", "V4"):
                out.append(render_text(PromptSpec(crop, arms, variant)))  # type: ignore[arg-type]
    return out


def tokenizer(end: str, vocab: int = 400) -> Any:
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab, special_tokens=SPECIAL, initial_alphabet=pre_tokenizers.ByteLevel.alphabet()
    )
    tok.train_from_iterator(_corpus(), trainer)
    return PreTrainedTokenizerFast(
        tokenizer_object=tok, pad_token="<pad>", bos_token="<s>", eos_token=end,
        extra_special_tokens={"image_token": "<image>"},
    )  # fmt: skip


def _text_config(tok: Any, hidden: int) -> Any:
    from transformers import LlamaConfig

    return LlamaConfig(
        hidden_size=hidden, intermediate_size=2 * hidden, num_hidden_layers=2, num_attention_heads=2,
        num_key_value_heads=2, vocab_size=len(tok), max_position_embeddings=8192, pad_token_id=tok.pad_token_id,
        bos_token_id=tok.bos_token_id, eos_token_id=tok.eos_token_id,
    )  # fmt: skip


def build(arch: str, folder: Path, seed: int = 0, hidden: int = 32, template: bool = True) -> Path:
    """A tiny model of `arch` saved into `folder` (weights, config, processor, chat template)."""
    import torch

    tok = tokenizer(END[arch])
    image_id = tok.convert_tokens_to_ids("<image>")
    tmpl = chat_template(END[arch]) if template else None
    if arch == "llava":
        from transformers import (
            CLIPImageProcessor,
            CLIPVisionConfig,
            LlavaConfig,
            LlavaForConditionalGeneration,
            LlavaProcessor,
        )

        images = CLIPImageProcessor(size={"shortest_edge": 16}, crop_size={"height": 16, "width": 16})
        processor: Any = LlavaProcessor(
            image_processor=images, tokenizer=tok, patch_size=8, chat_template=tmpl,
            vision_feature_select_strategy="default", num_additional_image_tokens=1,
        )  # fmt: skip
        vision = CLIPVisionConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
                                  image_size=16, patch_size=8, projection_dim=16)  # fmt: skip
        config: Any = LlavaConfig(vision_config=vision, text_config=_text_config(tok, hidden), image_token_id=image_id,
                                  vision_feature_select_strategy="default", vision_feature_layer=-1)  # fmt: skip
        cls: Any = LlavaForConditionalGeneration
    elif arch == "idefics3":
        from transformers import (
            Idefics3Config,
            Idefics3ForConditionalGeneration,
            Idefics3ImageProcessor,
            Idefics3Processor,
            Idefics3VisionConfig,
        )

        images = Idefics3ImageProcessor(do_image_splitting=False, size={"longest_edge": 32},
                                        max_image_size={"longest_edge": 32})  # fmt: skip
        processor = Idefics3Processor(image_processor=images, tokenizer=tok, image_seq_len=4, chat_template=tmpl)
        vision = Idefics3VisionConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
                                      image_size=32, patch_size=8)  # fmt: skip
        config = Idefics3Config(vision_config=vision, text_config=_text_config(tok, hidden), image_token_id=image_id,
                                scale_factor=2, pad_token_id=tok.pad_token_id)  # fmt: skip
        cls = Idefics3ForConditionalGeneration
    else:
        raise ValueError(arch)
    torch.manual_seed(seed)
    model = cls(config).eval()
    folder.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder
