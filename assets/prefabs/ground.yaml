# Ground tiles, terrain and road pieces. Roads of whole scenes come from the road_network
# generator (see sim/procedural/roads.py), usually called from a scene factory.
description: ground, terrain and road pieces
prefabs:
  ground_grass_50:
    generator: ground_tile
    params: {size: [50, 50], cell: 10}
    layer: ground
    material: grass
  ground_gravel_20:
    generator: ground_tile
    params: {size: [20, 20], cell: 5}
    layer: ground
    material: gravel
  floor_concrete_20:
    generator: ground_tile
    params: {size: [20, 20], cell: 5}
    layer: floor
    material: concrete_floor
  terrain_hills_100:
    description: 100 x 100 m gently rolling grass terrain (flat at its edges)
    generator: terrain
    params: {size: [100, 100], cell: 4, amplitude: 1.2, wavelength: 60, flat_border: 10, seed: 1}
    layer: ground
    material: grass
  road_straight_40:
    description: 40 m two-lane road along x with sidewalks and markings
    generator: road_straight
    params: {length: 40, road_width: 7.0, sidewalk_width: 2.0}
    parts:
      road: {layer: road, material: asphalt}
      sidewalk: {layer: sidewalk, material: paving}
      markings: {layer: road, material: road_paint}
