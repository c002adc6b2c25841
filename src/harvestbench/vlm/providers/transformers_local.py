"""Open-weights vision-language models in this process, on `transformers` (`provider: transformers`).

A local weights folder (`weights:` or `weights_env:` in the registry entry) is loaded with
`AutoProcessor` and `AutoModelForImageTextToText` (a model type that class does not know: the
class its `config.json` names), from local files only: never a download. The prompt goes through
the checkpoint's own chat template with the images the API providers get (images first, then
the text); decoding is greedy unless the entry sets a temperature. Samples come in batches
(`batch_size`), left-padded, so with greedy decoding a reply does not depend on its batch.
Usage is counted from the token ids (prompt tokens with the image tokens; generated tokens up
to and including the end token); cost is unknown; a reply's `latency_s` is its batch's wall
time divided by the batch's size. Out of memory on a batch splits it in halves, down to one
sample; a sample that fails alone is an error of kind `resources` naming its image size and the
memory in use. Options and defaults: `weights.LocalOptions`, docs/spec.md section 8.3.
"""

from __future__ import annotations

import asyncio
import gc
import io
import os
import threading
import time
from collections.abc import Sequence
from typing import Any

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.providers.base import Provider, batch_of_one
from harvestbench.vlm.providers.weights import LocalOptions, fingerprint, folder_problem, local_options
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, ProviderError, Usage

# never a download: the hub is not asked, whatever the environment says
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"

PIXEL_OPTIONS = ("min_pixels", "max_pixels")


def load_model(folder: str, options: LocalOptions) -> tuple[Any, Any]:
    """(model, processor) of a weights folder, from local files only; a processor without a chat
    template, or image size bounds its processor does not take, is a ValueError."""
    import torch
    import transformers
    from transformers.models.auto.modeling_auto import MODEL_FOR_IMAGE_TEXT_TO_TEXT_MAPPING_NAMES

    pixels = {k: v for k in PIXEL_OPTIONS if (v := getattr(options, k)) is not None}
    auto_processor: Any = transformers.AutoProcessor
    processor = auto_processor.from_pretrained(folder, local_files_only=True, **pixels)
    tokenizer = getattr(processor, "tokenizer", processor)
    if getattr(processor, "chat_template", None) is None and getattr(tokenizer, "chat_template", None) is None:
        raise ValueError(f"{folder}: its processor has no chat template")
    image_processor = getattr(processor, "image_processor", None)
    takes = getattr(getattr(image_processor, "valid_kwargs", None), "__annotations__", {})
    for k in pixels:
        if k not in takes and not hasattr(image_processor, k):
            raise ValueError(f"options.{k}: the image processor of {folder} ({type(image_processor).__name__}) "
                             "takes no such bound")  # fmt: skip
    tokenizer.padding_side = "left"
    config = transformers.AutoConfig.from_pretrained(folder, local_files_only=True)
    cls: Any = transformers.AutoModelForImageTextToText
    if config.model_type not in MODEL_FOR_IMAGE_TEXT_TO_TEXT_MAPPING_NAMES:  # the class its config names
        arch = (getattr(config, "architectures", None) or [""])[0]
        cls = getattr(transformers, arch, None)
        if cls is None:
            raise ValueError(f"{folder}: transformers has no image-text-to-text class for {config.model_type!r}")
    cuda = torch.cuda.is_available()
    dtype = options.dtype or ("bfloat16" if cuda else "float32")
    kwargs: dict[str, Any] = {"dtype": dtype if dtype == "auto" else getattr(torch, dtype), "local_files_only": True}
    if options.device_map is not None:  # sharded by `accelerate` (installed where it is used)
        kwargs["device_map"] = options.device_map
    model = cls.from_pretrained(folder, attn_implementation=options.attn_implementation, **kwargs)
    if options.device_map is None:  # one device: the first GPU, else the CPU
        model = model.to("cuda:0" if cuda else "cpu")
    return model.eval(), processor


def memory_in_use() -> str:
    """The memory in use now: the GPU's allocated and total, else this process's resident size."""
    import torch

    if torch.cuda.is_available():
        used, total = torch.cuda.memory_allocated(), torch.cuda.get_device_properties(0).total_memory
        return f"{used / 2**30:.1f} GiB of {total / 2**30:.1f} GiB GPU memory allocated"
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return f"{pages * os.sysconf('SC_PAGE_SIZE') / 2**20:.0f} MiB resident"
    except (OSError, ValueError, IndexError):
        return "memory in use unknown"


class TransformersProvider(Provider):
    name = "transformers"
    # no wire limit: the images go to the processor as they are sent to the API providers
    # (which resizes them, within min_pixels / max_pixels where it takes them)
    limits = ImageLimits(max_long_edge=2048, max_bytes=20 * 1024 * 1024)

    def __init__(self, entry: ModelEntry, timeout_s: float = 120.0, **_: object) -> None:
        super().__init__(entry)
        folder = entry.weights_dir()
        problem = folder_problem(folder, entry.weights_env)
        if problem is not None or folder is None:
            raise ValueError(f"{entry.name}: {problem}")
        self.options = local_options(entry.options, entry.name)
        self.folder = folder
        self.batch_size = entry.batch_size or 1
        self.identity = fingerprint(folder, self.options)
        import torch

        self._torch = torch
        self.model, self.processor = load_model(folder, self.options)
        self.tokenizer = getattr(self.processor, "tokenizer", self.processor)
        self._lock = threading.Lock()  # one batch at a time on this model copy
        self.batches: list[int] = []  # the size of each batch generated (splits included)

    @classmethod
    def identity_of(cls, entry: ModelEntry) -> str | None:
        folder = entry.weights_dir()
        if folder is None:
            raise ValueError(f"{entry.name}: {folder_problem(folder, entry.weights_env)}")
        return fingerprint(folder, local_options(entry.options, entry.name))

    async def complete(self, request: ModelRequest) -> ModelReply:
        return await batch_of_one(self, request)

    async def complete_batch(self, requests: Sequence[ModelRequest]) -> list[ModelReply | ProviderError]:
        return await asyncio.to_thread(self.generate_batch, list(requests))

    def generate_batch(self, requests: list[ModelRequest]) -> list[ModelReply | ProviderError]:
        """A reply or an error for each request, in order (blocking; one batch at a time)."""
        with self._lock:
            return self._split(requests)

    def _split(self, requests: list[ModelRequest]) -> list[ModelReply | ProviderError]:
        """The batch generated; out of memory: its halves, down to one sample (`resources`)."""
        torch = self._torch
        try:
            return self._generate(requests)
        except torch.OutOfMemoryError:
            self._free()
            if len(requests) == 1:
                return [ProviderError("resources", self._resources(requests[0]))]
            half = (len(requests) + 1) // 2
            return self._split(requests[:half]) + self._split(requests[half:])
        except Exception as exc:  # a processor or model fault: these samples' error, never the run's
            message = f"{type(exc).__name__}: {exc}"[:300]
            return [ProviderError("internal", message) for _ in requests]

    def _free(self) -> None:
        gc.collect()
        if self._torch.cuda.is_available():
            self._torch.cuda.empty_cache()

    def _resources(self, request: ModelRequest) -> str:
        sizes = ", ".join(f"{im.width}x{im.height}" for im in request.images) or "none"
        return f"out of memory on this sample alone (batch size 1; images {sizes} px); {memory_in_use()}"

    def _inputs(self, requests: list[ModelRequest]) -> Any:
        """The batch's model inputs: each prompt through the chat template, left-padded."""
        from PIL import Image

        texts, images = [], []
        for r in requests:
            content: list[dict[str, Any]] = [{"type": "image"} for _ in r.images]
            content.append({"type": "text", "text": r.text})
            messages = [{"role": "user", "content": content}]
            texts.append(self.processor.apply_chat_template(messages, tokenize=False, add_generation_prompt=True))
            images.append([Image.open(io.BytesIO(im.data)).convert("RGB") for im in r.images])
        kwargs: dict[str, Any] = {"text": texts, "padding": True, "return_tensors": "pt"}
        if any(images):
            kwargs["images"] = images
        return self.processor(**kwargs).to(self.model.device)

    def _decoding(self, requests: list[ModelRequest]) -> dict[str, Any]:
        params = requests[0].params  # one model's samples: one entry's parameters
        pad = self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else self.tokenizer.eos_token_id
        out: dict[str, Any] = {"max_new_tokens": params.max_output_tokens, "pad_token_id": pad}
        if params.temperature:  # sampling: seeded, per batch
            self._torch.manual_seed(self.options.seed)
            return {**out, "do_sample": True, "temperature": params.temperature}
        return {**out, "do_sample": False, "num_beams": 1, "temperature": None, "top_p": None, "top_k": None}

    def _end_ids(self) -> set[int]:
        ids = getattr(self.model.generation_config, "eos_token_id", None)
        ends = set(ids if isinstance(ids, list) else [] if ids is None else [ids])
        if self.tokenizer.eos_token_id is not None:
            ends.add(self.tokenizer.eos_token_id)
        return ends

    def _generate(self, requests: list[ModelRequest]) -> list[ModelReply | ProviderError]:
        torch = self._torch
        self.batches.append(len(requests))
        t0 = time.perf_counter()
        batch = self._inputs(requests)
        with torch.inference_mode():
            out = self.model.generate(**batch, **self._decoding(requests))
        seconds = (time.perf_counter() - t0) / len(requests)
        prompt_len, ends = batch["input_ids"].shape[1], self._end_ids()
        replies: list[ModelReply | ProviderError] = []
        for row in range(len(requests)):
            ids = out[row, prompt_len:].tolist()
            stop = next((i for i, t in enumerate(ids) if t in ends), None)
            kept = ids if stop is None else ids[: stop + 1]
            text = self.tokenizer.decode(kept, skip_special_tokens=True)
            usage = Usage(int(batch["attention_mask"][row].sum()), len(kept), 0, 0)
            replies.append(ModelReply(text, usage, seconds, None, "length" if stop is None else "stop"))
        return replies
