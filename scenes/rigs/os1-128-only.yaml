# A LiDAR-only rig for place-recognition traversals: one Ouster OS1-128 on the roof.
name: os1-128-roof
sensors:
  - name: lidar
    type: lidar
    preset: os1-128
    options: {columns: 1024}
    xyz: [0.0, 0.0, 1.9]
