# Table 3: prompt ablation V1-V6; mean and std across models per crop (tables/variants.md).
name: ablation
description: "Paper Table 3 (prompt ablation V1-V6)"
datasets: [synthetic-apple, synthetic-citrus]
planners: [optimal]
models: keyed
variants: [V1, V2, V3, V4, V5, V6]
# response_formats: [free, json_schema]  # uncomment to compare free replies with schema-constrained ones (2x the calls)
arms: [3]
time_limit_s: 10.0  # planners' deterministic work budget per scene (units of about 1 s of one core: the same on any machine); tables note where optimality was not proven
group_by: [method, variant, dataset]
figures: [harvested_vs_delta]
