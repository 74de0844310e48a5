# Trees (three types, four variants each: different seeds and sizes, so scattered forests are
# not clones), bushes and hedges. Tree parts: trunk (layer tree_trunk), canopy (tree_canopy).
description: vegetation
prefabs:
  tree_oak:
    generator: tree_oak
    params: {height: 9.0, crown_radius: 3.2, seed: 11}
    parts: &oak_parts
      trunk: {layer: tree_trunk, material: bark}
      canopy: {layer: tree_canopy, material: leaves}
  tree_oak_2:
    generator: tree_oak
    params: {height: 10.5, crown_radius: 3.8, trunk_radius: 0.34, blobs: 8, seed: 12}
    parts: *oak_parts
  tree_oak_3:
    generator: tree_oak
    params: {height: 7.5, crown_radius: 2.7, trunk_radius: 0.22, lean_deg: 12, seed: 13}
    parts: *oak_parts
  tree_oak_4:
    generator: tree_oak
    params: {height: 8.5, crown_radius: 3.0, blobs: 7, branches: 5, seed: 14}
    parts:
      trunk: {layer: tree_trunk, material: bark}
      canopy: {layer: tree_canopy, material: leaves_light}
  tree_pine:
    generator: tree_pine
    params: {height: 14.0, crown_radius: 2.4, seed: 21}
    parts: &pine_parts
      trunk: {layer: tree_trunk, material: bark}
      canopy: {layer: tree_canopy, material: needles}
  tree_pine_2:
    generator: tree_pine
    params: {height: 17.0, crown_radius: 2.8, tiers: 8, trunk_radius: 0.26, seed: 22}
    parts: *pine_parts
  tree_pine_3:
    generator: tree_pine
    params: {height: 10.0, crown_radius: 2.0, tiers: 6, seed: 23}
    parts: *pine_parts
  tree_pine_4:
    generator: tree_pine
    params: {height: 12.5, crown_radius: 2.6, tiers: 7, lean_deg: 6, seed: 24}
    parts: *pine_parts
  tree_birch:
    generator: tree_birch
    params: {height: 11.0, crown_radius: 1.8, seed: 31}
    parts: &birch_parts
      trunk: {layer: tree_trunk, material: birch_bark}
      canopy: {layer: tree_canopy, material: leaves_light}
  tree_birch_2:
    generator: tree_birch
    params: {height: 12.0, crown_radius: 1.9, stems: 2, seed: 32}
    parts: *birch_parts
  tree_birch_3:
    generator: tree_birch
    params: {height: 9.0, crown_radius: 1.6, blobs: 6, seed: 33}
    parts: *birch_parts
  tree_birch_4:
    description: poplar-like (tall, very narrow crown)
    generator: tree_birch
    params: {height: 15.0, crown_radius: 1.3, blobs: 7, lean_deg: 2, seed: 34}
    parts:
      trunk: {layer: tree_trunk, material: bark}
      canopy: {layer: tree_canopy, material: leaves}
  bush:
    generator: bush
    params: {radius: 0.9, height: 1.1, seed: 41}
    layer: vegetation
    material: shrub
  bush_2:
    generator: bush
    params: {radius: 1.3, height: 1.5, blobs: 5, seed: 42}
    layer: vegetation
    material: shrub
  bush_3:
    generator: bush
    params: {radius: 0.6, height: 0.7, blobs: 3, seed: 43}
    layer: vegetation
    material: leaves_light
  hedge_4m:
    generator: hedge
    params: {length: 4.0, width: 0.8, height: 1.2, seed: 44}
    layer: vegetation
    material: shrub
