# The H100 mix-ratio sweep of issue 5 (DeepLabV3+ ResNet-50 at the reference's 513 x 513).
data: {target: [tree], size: [513, 513], test_count: 40}
model: {encoder: resnet50}
train: {steps: 150, batch: 8, lr: 0.0003, workers: 6, device: cuda, checkpoint_every: 0}
