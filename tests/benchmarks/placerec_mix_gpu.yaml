# The H100 place-recognition sim:real sweep of issue 9: the stand-in real town (seed 1, noisy
# OS1-64) with its train / gallery / q1 traversals, the sim town (seed 0, clean OS1-64) sim_a ..
# sim_d; ResNet-18 + GeM from random initialisation, triplet loss on pose-distance tuples.
data: {train: [train], gallery: gallery, queries: [q1], width: 512}
model: {backbone: resnet18, pool: gem}
loss: {name: triplet, margin: 0.1}
batch: {P: 16, K: 4}
augment: {roll: true}
train: {epochs: 3, steps_per_epoch: 100, lr: 0.0003, seed: 0, eval_every: 3}
eval: {recall_n: [1, 5]}
