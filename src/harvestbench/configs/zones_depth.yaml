# Zone strategies and depth modes the paper describes but does not tabulate, plus depth-lifted rows
# (each record then carries metrics_depth_lifted beside its own metrics).
name: zones_depth
description: "Zone strategies x depth modes (beyond the paper's tables)"
datasets: [synthetic-apple, synthetic-citrus]
planners: [optimal]
models: keyed
variants: [V1]
zones: [none, x, z, grid]
depth: [none, image]
arms: [3]
time_limit_s: 10.0  # planners' deterministic work budget per scene (units of about 1 s of one core: the same on any machine); tables note where optimality was not proven
lift_depth: true
group_by: [method, zone, depth, dataset]
figures: [harvested_vs_delta]
