# A small fenced yard: a house, a driveway with a car, a bench and a lamp, and scattered trees
# and bushes. An example of the scene-file format (see sim/scenefile.py); it is registered as
# the built-in scene "yard" by its file name.
name: yard
description: fenced yard with a house, a car, trees and bushes (scene-file example)
seed: 0
library: builtin
ground_layers: [ground, road]
materials:
  lawn: {color: [0.33, 0.55, 0.25], reflectivity: 0.4, texture: grass, texture_scale: 0.5}
prefabs:
  yard_ground:
    generator: ground_tile
    params: {size: [40, 40], cell: 5}
    layer: ground
    material: lawn
  driveway:
    generator: ground_tile
    params: {size: [4, 14], cell: 3.5, z: 0.02}
    layer: road
    material: asphalt
instances:
  - {prefab: yard_ground, name: ground}
  - {prefab: house_a, position: [0, 6, 0], name: house}
  - {prefab: driveway, position: [10, -12, 0]}
  - {prefab: car_suv, position: [10, -11, 0.02], yaw_deg: 90, part_materials: {body: car_paint_green}}
  - {prefab: bench, position: [-8, -4, 0], yaw_deg: 180}
  - {prefab: park_lamp, position: [-6, -5, 0]}
  - {prefab: sign_info_board, position: [4, -18, 0]}
  # picket fence: south side (gap for the driveway), east, north, west
  - {prefab: fence_picket_5m, position: [-16.5, -19, 0]}
  - {prefab: fence_picket_5m, position: [-11.5, -19, 0]}
  - {prefab: fence_picket_5m, position: [-6.5, -19, 0]}
  - {prefab: fence_picket_5m, position: [-1.5, -19, 0]}
  - {prefab: fence_picket_5m, position: [3.5, -19, 0]}
  - {prefab: fence_picket_5m, position: [16.5, -19, 0], scale: [0.9, 1, 1]}
  - {prefab: fence_rail_5m, position: [19, -16.5, 0], yaw_deg: 90}
  - {prefab: fence_rail_5m, position: [19, -11.5, 0], yaw_deg: 90}
  - {prefab: fence_rail_5m, position: [19, -6.5, 0], yaw_deg: 90}
  - {prefab: fence_rail_5m, position: [19, -1.5, 0], yaw_deg: 90}
  - {prefab: fence_rail_5m, position: [19, 3.5, 0], yaw_deg: 90}
  - {prefab: fence_rail_5m, position: [19, 8.5, 0], yaw_deg: 90}
  - {prefab: fence_rail_5m, position: [19, 13.5, 0], yaw_deg: 90}
  - {prefab: fence_rail_5m, position: [19, 17.0, 0], yaw_deg: 90, scale: [0.4, 1, 1]}
  - {prefab: hedge_4m, position: [-17, 19, 0]}
  - {prefab: hedge_4m, position: [-13, 19, 0]}
  - {prefab: hedge_4m, position: [-9, 19, 0]}
  - {prefab: hedge_4m, position: [-5, 19, 0]}
  - {prefab: hedge_4m, position: [-1, 19, 0]}
  - {prefab: hedge_4m, position: [3, 19, 0]}
  - {prefab: hedge_4m, position: [7, 19, 0]}
  - {prefab: hedge_4m, position: [11, 19, 0]}
  - {prefab: hedge_4m, position: [15, 19, 0]}
  - {prefab: wall_garden_5m, position: [-19, -16.5, 0], yaw_deg: 90}
  - {prefab: wall_garden_5m, position: [-19, -11.5, 0], yaw_deg: 90}
  - {prefab: wall_garden_5m, position: [-19, -6.5, 0], yaw_deg: 90}
  - {prefab: wall_garden_5m, position: [-19, -1.5, 0], yaw_deg: 90}
  - {prefab: wall_garden_5m, position: [-19, 3.5, 0], yaw_deg: 90}
  - {prefab: wall_garden_5m, position: [-19, 8.5, 0], yaw_deg: 90}
  - {prefab: wall_garden_5m, position: [-19, 13.5, 0], yaw_deg: 90}
scatter:
  - prefabs: {tree_oak: 2, tree_oak_3: 1, tree_birch: 2, tree_birch_3: 1, tree_pine_3: 1}
    count: 12
    region: {box: [-16, -16, 16, 16]}
    exclude: [{box: [-10, -4, 10, 16]}, {box: [6, -19, 14, -3]}, {box: [-10, -7, -4, -2]}]
    min_spacing: 5.0
    scale: [0.85, 1.15]
    seed: 1
  - prefabs: [bush, bush_2, bush_3]
    count: 16
    region: {box: [-17.5, -17.5, 17.5, 17.5]}
    exclude: [{box: [-9, -3, 9, 15]}, {box: [7, -19, 13, -3]}, {box: [-9.5, -6, -4.5, -3]}]
    min_spacing: 2.0
    seed: 2
routes:
  walk: [[-8, -2, 0], [8, -2, 0], [8, 14, 0], [-8, 14, 0]]
