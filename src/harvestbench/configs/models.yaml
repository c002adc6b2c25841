# HarvestBench model registry: the paper's seven models. Add a model by adding an entry.
#
# provider: openai | anthropic | gemini | openai-compatible (any server speaking the OpenAI
#   chat-completions API: vLLM, Ollama, SGLang, LM Studio, hosted GLM endpoints) | transformers
#   (open weights loaded in this process, or in Ray actors, from a local folder; never downloaded)
# model_id: the id the provider expects
# base_url: optional; every provider accepts one (--base-url overrides it)
# base_url_env: an environment variable holding the base URL (for a server you run yourself);
#   an openai-compatible model with no base URL is not called, and `models: keyed` skips it
# api_key_env: the environment variable holding the key (keys are never written anywhere); a
#   key is only ever sent to its own provider's endpoint
# key_required: default true for openai, anthropic and gemini, false for openai-compatible
# params: default generation parameters (temperature 0 where the model allows it)
# price_per_mtok: USD per million input / output tokens, with its source and date; leave
#   input/output empty (null) when unknown: cost is then reported as unknown, never as 0.
# concurrency: connections at once to this provider
# batch_discount: the provider's batch-API discount off the list price (0.5: half price), with its
#   source and date; applied to the samples of a run with `batch:` (or --batch); fraction null when
#   unknown: a batch sample's cost is then unknown
# response_format: free (default) or json_schema: the reply constrained to the plan's JSON schema
# weights / weights_env (transformers): the weights folder, or the variable holding its path
# batch_size (transformers): samples per batch (default 1); the reply does not depend on it
# options (transformers): dtype (default bfloat16 on GPU, float32 on CPU), device_map (default
#   the first GPU, else the CPU; "auto" shards one copy over every GPU), attn_implementation
#   (sdpa), min_pixels / max_pixels (where the processor takes them), seed (0; for sampling),
#   num_gpus (1, per Ray actor) and num_cpus (1, per Ray actor without GPUs); docs/spec.md 8.3
#
# A file of your own (--registry FILE, `registry: FILE` in a run config, or HARVESTBENCH_REGISTRY)
# is merged over this one: an entry of the same name is yours.
models:
  gpt-4o:
    provider: openai
    model_id: gpt-4o
    api_key_env: OPENAI_API_KEY
    params: {temperature: 0.0, max_output_tokens: 4096}
    price_per_mtok:
      input: 2.50
      output: 10.00
      source: "OpenAI API pricing as listed at models.wingman.actor/models/openai/gpt-4o and deploybase.ai (stored copies)"
      date: "2026-12-11"
    batch_discount: {fraction: 0.5, source: "OpenAI Batch API, 50% off: an OpenAI staff answer at community.openai.com/t/1357069 and third-party guides (stored copies); OpenAI's own pricing page not seen", date: "2026-12-22"}
  gpt-5.5-pro:
    provider: openai
    model_id: gpt-5.5-pro
    api_key_env: OPENAI_API_KEY
    # reasoning models take no temperature
    params: {temperature: null, max_output_tokens: 16384}
    price_per_mtok: {input: null, output: null, source: "unknown: not verified", date: null}
    batch_discount: {fraction: 0.5, source: "OpenAI Batch API, 50% off: an OpenAI staff answer at community.openai.com/t/1357069 and third-party guides (stored copies); OpenAI's own pricing page not seen", date: "2026-12-22"}
  gemini-3-flash:
    provider: gemini
    model_id: gemini-3-flash
    api_key_env: GEMINI_API_KEY
    params: {temperature: 0.0, max_output_tokens: 8192}
    price_per_mtok: {input: null, output: null, source: "unknown: not verified", date: null}
    batch_discount: {fraction: 0.5, source: "Gemini API batch mode, 50% of the standard rate: developers.googleblog.com/scale-your-ai-workloads-batch-mode-gemini-api and ai.google.dev/gemini-api/docs/optimization (stored copies)", date: "2026-12-22"}
  claude-sonnet-3.5:
    provider: anthropic
    model_id: claude-3-5-sonnet-20241022
    api_key_env: ANTHROPIC_API_KEY
    params: {temperature: 0.0, max_output_tokens: 4096}
    price_per_mtok:
      input: 3.00
      output: 15.00
      source: "Anthropic list price for Claude 3.5 Sonnet, as in LangChain's Bedrock cost table (reference.langchain.com, stored copy)"
      date: "2026-12-11"
    batch_discount: {fraction: 0.5, source: "Message Batches cut costs by 50%: platform.claude.com/docs/en/build-with-claude/batch-processing (stored copy)", date: "2026-12-22"}
  claude-opus-4.7:
    provider: anthropic
    model_id: claude-opus-4-7
    api_key_env: ANTHROPIC_API_KEY
    params: {temperature: 0.0, max_output_tokens: 8192}
    price_per_mtok: {input: null, output: null, source: "unknown: not verified", date: null}
    batch_discount: {fraction: 0.5, source: "Message Batches cut costs by 50%: platform.claude.com/docs/en/build-with-claude/batch-processing (stored copy)", date: "2026-12-22"}
  qwen2.5-vl-7b:
    provider: openai-compatible
    model_id: Qwen/Qwen2.5-VL-7B-Instruct
    # your vLLM / SGLang server, e.g. HARVESTBENCH_QWEN_BASE_URL=http://127.0.0.1:8000/v1
    base_url_env: HARVESTBENCH_QWEN_BASE_URL
    api_key_env: HARVESTBENCH_OPENAI_COMPATIBLE_KEY
    params: {temperature: 0.0, max_output_tokens: 4096}
    price_per_mtok: {input: null, output: null, source: "self-hosted: no per-token price", date: null}
  glm-4.5v:
    provider: openai-compatible
    model_id: glm-4.5v
    base_url: https://open.bigmodel.cn/api/paas/v4
    api_key_env: ZHIPUAI_API_KEY
    key_required: true
    params: {temperature: 0.0, max_output_tokens: 4096}
    price_per_mtok: {input: null, output: null, source: "unknown: not verified", date: null}
  qwen2.5-vl-7b-local:
    provider: transformers
    model_id: Qwen/Qwen2.5-VL-7B-Instruct
    # a folder holding the downloaded checkpoint (README: "Open-weights models in-process")
    weights_env: HARVESTBENCH_QWEN_WEIGHTS
    batch_size: 8
    options: {attn_implementation: sdpa}
    params: {temperature: 0.0, max_output_tokens: 4096}
    price_per_mtok: {input: null, output: null, source: "self-hosted: no per-token price", date: null}
  glm-4.5v-local:
    provider: transformers
    model_id: zai-org/GLM-4.5V
    # a mixture of experts too large for one GPU: one copy sharded over the GPUs of one node
    weights_env: HARVESTBENCH_GLM_WEIGHTS
    batch_size: 4
    options: {attn_implementation: sdpa, device_map: auto, num_gpus: 8}
    params: {temperature: 0.0, max_output_tokens: 4096}
    price_per_mtok: {input: null, output: null, source: "self-hosted: no per-token price", date: null}
