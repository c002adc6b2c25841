"""Experiments: configs, samples, executors, the run driver and rescoring."""

from harvestbench.experiments.config import ConfigError, RunConfig, load_config
from harvestbench.experiments.run import RunSummary, run_experiment

__all__ = ["ConfigError", "RunConfig", "RunSummary", "load_config", "run_experiment"]
