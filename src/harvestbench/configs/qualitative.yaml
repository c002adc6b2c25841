# The qualitative figure: one 6-fruit apple scene, 3 arms, the optimal plan beside every model.
name: qualitative
description: "Paper qualitative figure (one 6-fruit apple scene, 3 arms)"
datasets: [synthetic-apple]
scenes: [synthetic-apple-0004]
planners: [optimal, traditional]
models: keyed
variants: [V1]
arms: [3]
time_limit_s: 10.0  # planners' deterministic work budget per scene (units of about 1 s of one core: the same on any machine); tables note where optimality was not proven
group_by: [method, dataset]
figures: [qualitative]
