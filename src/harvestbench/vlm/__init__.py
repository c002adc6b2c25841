"""The model route: prompts, providers, cache, and the asynchronous query runner."""
