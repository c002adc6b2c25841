# Arm arrays (docs/spec.md section 3.1, beyond the paper): the same total arm counts in different
# layouts, rows x arms per row (4 arms: 1x4, 2x2, 4x1; 6 arms: 1x6, 2x3, 3x2), each array with both
# partitions of the rows' bands, on scenes with a canopy tall enough for 2-4 rows. The tables
# `layouts.md` and the `layouts` figure give makespan and harvested ratio by layout.
name: arm_layout
description: "Arm layouts: 4 and 6 arms in rows at several heights, equal-load and equal-height bands"
datasets: [synthetic-apple-tall]
planners: [optimal, zone, greedy, traditional]
models: keyed
variants: [V1]
layouts: [[1, 4], [2, 2], [4, 1], [1, 6], [2, 3], [3, 2]]
partition: [equal_load, equal_height]
time_limit_s: 10.0  # planners' deterministic work budget per scene, shared equally by an array's rows
group_by: [method, layout, partition, dataset]
figures: [layouts, harvested_vs_delta]
