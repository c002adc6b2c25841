# Table 4: 2 arms; scenes grouped <5, 5-10, >10 fruits.
name: fruit_count
description: "Paper Table 4 (fruit-count scalability)"
datasets: [synthetic-apple, synthetic-citrus]
planners: [optimal, traditional]
models: keyed
variants: [V1]
arms: [2]
time_limit_s: 10.0  # planners' deterministic work budget per scene (units of about 1 s of one core: the same on any machine); tables note where optimality was not proven
group_by: [method, fruit_group, dataset]
figures: [fruit_count]
