# Buildings: flat-roofed blocks, gabled houses, office towers. Footprint centred on the
# origin, main entrance facing -y. Parts: walls, roof, windows, doors.
description: buildings
prefabs:
  building_block_a:
    description: 4-storey brick apartment block, 20 x 14 m
    generator: building_block
    params: {width: 20, depth: 14, floors: 4, seed: 1}
    layer: building
    material: brick
    parts: &block_parts
      walls: {layer: building}
      roof: {layer: roof, material: roof_membrane}
      windows: {layer: window, material: glass}
      doors: {layer: door, material: wood_door}
  building_block_b:
    description: 5-storey plastered block with shop fronts, 24 x 14 m
    generator: building_block
    params: {width: 24, depth: 14, floors: 5, shop_front: true, doors: 2, seed: 2}
    layer: building
    material: plaster_cream
    parts: *block_parts
  building_block_c:
    description: 3-storey wide office/commercial block, 30 x 16 m
    generator: building_block
    params: {width: 30, depth: 16, floors: 3, floor_height: 3.6, window_width: 2.2, window_height: 1.8, window_spacing: 3.0, doors: 2, rooftop_units: 4, seed: 3}
    layer: building
    material: plaster_grey
    parts:
      walls: {layer: building}
      roof: {layer: roof, material: roof_membrane}
      windows: {layer: window, material: glass}
      doors: {layer: door, material: metal_door}
  house_a:
    description: 2-storey gabled house, 10 x 8 m, tiled roof
    generator: building_house
    params: {width: 10, depth: 8, floors: 2, seed: 4}
    layer: building
    material: plaster_white
    parts: &house_parts
      walls: {layer: building}
      roof: {layer: roof, material: roof_tiles}
      windows: {layer: window, material: glass}
      doors: {layer: door, material: wood_door}
  house_b:
    description: 1-storey brick bungalow, 9 x 7 m, slate roof
    generator: building_house
    params: {width: 9, depth: 7, floors: 1, roof_pitch_deg: 30, seed: 5}
    layer: building
    material: brick
    parts:
      walls: {layer: building}
      roof: {layer: roof, material: roof_slate}
      windows: {layer: window, material: glass}
      doors: {layer: door, material: wood_door}
  house_c:
    description: 2-storey gabled house, 12 x 9 m, steep roof
    generator: building_house
    params: {width: 12, depth: 9, floors: 2, roof_pitch_deg: 42, seed: 6}
    layer: building
    material: plaster_cream
    parts: *house_parts
  tower_a:
    description: 12-storey glass office tower, 24 x 20 m
    generator: building_tower
    params: {width: 24, depth: 20, floors: 12, seed: 7}
    layer: building
    material: facade_panel
    parts: &tower_parts
      walls: {layer: building}
      roof: {layer: roof, material: roof_membrane}
      windows: {layer: window, material: tinted_glass}
      doors: {layer: door, material: glass}
  tower_b:
    description: 18-storey stepped office tower, 28 x 24 m
    generator: building_tower
    params: {width: 28, depth: 24, floors: 18, tiers: 2, setback: 4, seed: 8}
    layer: building
    material: concrete
    parts: *tower_parts
