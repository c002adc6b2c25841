# Table 2: every model beside the Optimal planner and the Traditional pipeline; both crops, V1, 3 arms.
# models: keyed = every registry model whose API key is set (override with --models).
name: master
description: "Paper Table 2 (master table)"
datasets: [synthetic-apple, synthetic-citrus]
planners: [optimal, traditional, zone, greedy]
models: keyed
variants: [V1]
arms: [3]
time_limit_s: 10.0  # planners' deterministic work budget per scene (units of about 1 s of one core: the same on any machine); tables note where optimality was not proven
group_by: [method, dataset]
figures: [harvested_vs_delta, errors]
