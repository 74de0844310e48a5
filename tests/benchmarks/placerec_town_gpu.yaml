# The H100 run of tests/benchmarks/placerec_town.py (see RESULTS.md).
data: {train: [train], gallery: gallery, width: 512}
model: {backbone: resnet50, pool: gem}
loss: {name: triplet, margin: 0.1}
batch: {P: 16, K: 4, hard_negatives: 2, refresh_every: 200}
augment: {roll: false, erase: true}
train: {epochs: 8, steps_per_epoch: 150, lr: 0.0001, seed: 0}
