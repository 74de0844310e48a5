# Second H100 run: training on the train and gallery traversals (Publication II's overlapping
# split), Hermans batch-hard soft-margin loss, random panorama roll.
data: {train: [train, gallery], gallery: gallery, width: 512}
model: {backbone: resnet50, pool: gem}
loss: {name: hermans}
batch: {P: 16, K: 4, hard_negatives: 2, refresh_every: 200}
augment: {roll: true, erase: true}
train: {epochs: 8, steps_per_epoch: 150, lr: 0.0001, seed: 0}
