# dr-town as first built (issue 15), kept so that the results recorded with it can be reproduced.
# `dr-town` adds the two ranges chosen on validation (night in sun_sky, more LiDAR dropout).
# `simgen scenario show dr-town-v1` lists every parameter with its sampler and sample draws.
name: dr-town-v1
description: town with randomized placement, tree/building/car shapes, colours and textures, lighting and fog, camera effects, LiDAR noise and per-traversal changes
scene: town
frames_per_iteration: 24
randomizers:
  extra_trees:
    type: scatter
    scope: iteration
    params:
      prefab: {categorical: [tree_oak, tree_oak_2, tree_pine, tree_pine_3, tree_birch, tree_birch_4, bush, bush_2], weights: [2, 2, 2, 1, 2, 1, 1, 1]}
      count: {int_range: [15, 40]}
      min_spacing_m: 1.5
      scale: {uniform: [0.7, 1.3]}
      route_clearance_m: 3.0
  distractors:
    scope: iteration
    params:
      count: {int_range: [5, 15]}
      size_m: {log_uniform: [0.3, 1.5]}
  tree_shape: {scope: iteration}
  building_shape: {scope: iteration}
  vehicle_shape: {scope: iteration}
  texture:
    scope: iteration
    params:
      probability: 0.25
  reflectivity: {scope: iteration}
  material_color: {scope: frame}
  instance_color: {scope: frame}
  sun_sky: {scope: frame}
  fog: {scope: frame}
  camera_fov: {scope: iteration}
  camera_pose: {scope: frame}
  camera_effects: {scope: frame}
  lidar_mount: {scope: traversal}
  lidar_noise: {scope: frame}
  object_changes: {scope: traversal}
  traversal_drive: {scope: traversal}
