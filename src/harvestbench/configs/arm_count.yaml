# Table 5: 2, 3 and 4 arms on the 5-10 fruit scenes.
name: arm_count
description: "Paper Table 5 (arm-count scalability)"
datasets: [synthetic-apple, synthetic-citrus]
fruit_groups: ["5-10"]
planners: [optimal, traditional]
models: keyed
variants: [V1]
arms: [2, 3, 4]
time_limit_s: 10.0  # planners' deterministic work budget per scene (units of about 1 s of one core: the same on any machine); tables note where optimality was not proven
group_by: [method, arms, dataset]
figures: [arm_count]
