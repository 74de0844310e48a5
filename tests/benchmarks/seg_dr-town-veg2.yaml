# dr-town with still wider vegetation ranges: a candidate rejected on validation (see seg_dr-town-veg.yaml)
extends: dr-town-v1
name: dr-town-veg2
randomizers:
  extra_trees:
    params:
      prefab: {categorical: [tree_oak, tree_oak_2, tree_oak_3, tree_oak_4, tree_pine, tree_pine_2, tree_pine_3, tree_pine_4, tree_birch, tree_birch_2, tree_birch_3, tree_birch_4, bush, bush_2, bush_3]}
      count: {int_range: [60, 120]}
      scale: {uniform: [0.6, 1.5]}
      route_clearance_m: 2.0
  tree_shape:
    params:
      variants: 6
      height_scale: {uniform: [0.5, 1.7]}
      crown_scale: {uniform: [0.5, 1.7]}
      lean_deg: {uniform: [0.0, 15.0]}
