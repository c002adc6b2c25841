# What `make demo` runs: every row that needs no key, on subsets of both synthetic suites and the
# real ak-fuji scenes, plus every registry model whose key is set.
name: demo
description: "HarvestBench demo"
datasets: [synthetic-apple, synthetic-citrus, ak-fuji]
limit: 12
planners: [optimal, traditional, zone, greedy]
models: keyed
variants: [V1]
arms: [3]
time_limit_s: 2.0  # planners' deterministic work budget per scene (units of about 1 s of one core: the same on any machine)
group_by: [method, dataset]
figures: [harvested_vs_delta, errors, qualitative]
