# The STAND-IN "real" domain of the place-recognition mix demo (simulated, not real data): the
# same OS1-64 with the preset's realistic noise model (range noise, range- and intensity-dependent
# dropout), driven through a town built with another seed.
name: os1-64-standin-real
sensors:
  - name: lidar
    type: lidar
    preset: os1-64
    options: {columns: 1024}
    noise: true
    xyz: [0.0, 0.0, 1.9]
