# CPU stand-in for the H100 sweep of issue 5 (tests/benchmarks/seg_sweep_gpu.yaml): MobileNetV2 at 192 x 192.
data: {target: [tree], size: [192, 192], test_count: 40}
model: {encoder: mobilenet_v2}
train: {steps: 120, batch: 4, lr: 0.001, workers: 1, device: cpu, checkpoint_every: 0}
