# The STAND-IN "real" domain of the place-recognition mix demo (simulated, not real data): the
# same OS1-64 with the preset's realistic noise model (range noise, range- and intensity-dependent
# dropout), driven through a town built with another seed. The noise is the model this target
# domain was made with for issues 9 and 15 (the preset's [ASSUMED] model before the OS1-128
# calibration), written out so that the target stays what the recorded results measured.
name: os1-64-standin-real
sensors:
  - name: lidar
    type: lidar
    preset: os1-64
    options: {columns: 1024}
    noise: {range_sigma_m: 0.03, dropout_base: 0.002, dropout_range: 0.08, dropout_low_intensity: 0.4}
    xyz: [0.0, 0.0, 1.9]
