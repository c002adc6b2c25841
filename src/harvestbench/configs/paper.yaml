# The paper's setting (Tables 2-5 setting: Table 2 layout) on the paper's real data.
# Seven models, prompt V1, 3 arms, the Optimal planner, and the Traditional (oracle) pipeline as
# the paper built it: GroundingDINO (confidence 0.3, NMS IoU 0.789) + SAM2 + DBSCAN lifting.
#
# datasets: scene folders you import first (README, "Real orchard data (paper setting)"):
#   harvestbench data import voc  FUJI_SRC   data/fuji-rgbd   --crop apple
#   harvestbench data import coco CITRUS_SRC data/citrus-rgbd --crop citrus
# Paths are relative to the directory you run `harvestbench run` from; edit them to your folders.
# perception: the weight folders (saved by save_pretrained, e.g. huggingface-cli download
#   IDEA-Research/grounding-dino-tiny --local-dir weights/grounding-dino-tiny); a missing folder
#   stops the run before any sample. A list of pipelines gives one Traditional row each.
# models: the registry's seven (configs/models.yaml); those without a key set are refused at
#   start (leave them out with --models).
name: paper
description: "Paper setting: seven VLMs vs Optimal and Traditional (GroundingDINO + SAM2) on the real Fuji and citrus sets"
datasets: [./data/fuji-rgbd, ./data/citrus-rgbd]
planners: [optimal, traditional]
perception:
  - detector: grounding-dino
    segmenter: sam2
    weights: ./weights/grounding-dino-tiny
    sam2_weights: ./weights/sam2.1-hiera-tiny
    box_threshold: 0.3
    text_threshold: 0.25
    nms_iou: 0.789
  - detector: shape+color  # the no-weights default (docs/perception.md): shape + depth, plus depth-gated colour detections
    segmenter: box
models: [gpt-4o, gpt-5.5-pro, gemini-3-flash, claude-sonnet-3.5, claude-opus-4.7, qwen2.5-vl-7b, glm-4.5v]
variants: [V1]
arms: [3]
time_limit_s: 10.0  # planners' deterministic work budget per scene (units of about 1 s of one core: the same on any machine)
group_by: [method, dataset]
figures: [harvested_vs_delta, errors]
