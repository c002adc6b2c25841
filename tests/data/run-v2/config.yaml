name: v2
description: ''
datasets:
- @SCENES@
limit: null
fruit_groups: null
scenes: null
planners:
- zone
- greedy
- traditional
models: []
variants:
- V1
zones:
- none
depth:
- none
arms:
- 2
repeats: 1
lift_depth: false
time_limit_s: 2.0
wall_limit_s: null
seed: 0
group_by:
- method
- dataset
figures: []
concurrency: null
max_attempts: 5
retry_base_s: 1.0
timeout_s: 120.0
base_url: null
robot:
  speed: 1.0
  accel: 2.0
  detach_time_s: 1.0
  min_gap_m: 0.1
  padding_m: 0.1
perception:
- detector: color
  segmenter: box
  weights: null
  sam2_weights: null
  box_threshold: 0.3
  text_threshold: 0.25
  nms_iou: 0.789
threads: 1
executor:
  kind: local
  address: null
  cpus_per_task: null
  perception_actors: null
  max_retries: 3
