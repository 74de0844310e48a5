# Domain-randomized town: every randomizer group on, ranges around the town's own look.
# Two ranges were chosen on the stand-in real domains' validation splits only (issue 15,
# tests/benchmarks/RESULTS.md): night in a quarter of the frames (sim-only segmentation models had
# called the night sky "tree") and LiDAR dropout 0.1-0.35 (the real training traversal has 56 %
# no-return pixels, dr-town-v1's sim 37 %). `dr-town-v1` is the scenario without them.
# `simgen scenario show dr-town` lists every parameter with its sampler and sample draws.
name: dr-town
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
  sun_sky:
    scope: frame
    params:
      time_of_day: {categorical: [dawn, noon, dusk, night], weights: [1.0, 3.0, 1.0, 1.6667]}
  fog: {scope: frame}
  camera_fov: {scope: iteration}
  camera_pose: {scope: frame}
  camera_effects: {scope: frame}
  lidar_mount: {scope: traversal}
  lidar_noise:
    scope: frame
    params:
      dropout: {uniform: [0.1, 0.35]}
  object_changes: {scope: traversal}
  traversal_drive: {scope: traversal}
