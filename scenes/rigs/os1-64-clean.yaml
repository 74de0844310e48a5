# The simulated domain of the place-recognition mix demo: an Ouster OS1-64 with a perfect
# (noise-free) sensor model, on the roof.
name: os1-64-clean
sensors:
  - name: lidar
    type: lidar
    preset: os1-64
    options: {columns: 1024}
    noise: false
    xyz: [0.0, 0.0, 1.9]
