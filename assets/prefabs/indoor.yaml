# Indoor furniture and fittings. Furniture's front (the user side) faces -y; doors stand in
# the x-z plane, hinged at x = -width/2 and swinging towards +y.
description: indoor furniture and doors
prefabs:
  desk_office:
    generator: desk
    params: {width: 1.6, depth: 0.8, monitor: true, seed: 61}
    layer: desk
    parts: {main: {material: desk_white}, monitor: {material: plastic_black}}
  desk_wood:
    generator: desk
    params: {width: 1.4, depth: 0.7, monitor: true, pedestal: false, legs: post, seed: 62}
    layer: desk
    parts: {main: {material: laminate}, monitor: {material: plastic_black}}
  meeting_table:
    generator: desk
    params: {width: 3.2, depth: 1.2, monitor: false, pedestal: false, legs: post}
    layer: desk
    material: laminate
  chair_office:
    generator: chair
    params: {style: office, seed: 63}
    layer: chair
    material: fabric
  chair_simple:
    generator: chair
    params: {style: simple}
    layer: chair
    material: laminate
  bookshelf:
    generator: shelf
    params: {width: 1.0, depth: 0.35, height: 2.0, levels: 5, seed: 64}
    layer: shelf
    parts: {frame: {material: laminate}, items: {material: books}}
  shelf_low:
    generator: shelf
    params: {width: 1.6, depth: 0.45, height: 1.1, levels: 2, fill: 0.5, seed: 65}
    layer: shelf
    parts: {frame: {material: desk_white}, items: {material: books}}
  door_interior:
    generator: door
    params: {width: 0.9, height: 2.1, frame_depth: 0.16}
    layer: door
    parts: {leaf: {material: wood_door}, frame: {material: painted_metal}}
  door_interior_ajar:
    generator: door
    params: {width: 0.9, height: 2.1, frame_depth: 0.16, open_deg: 35}
    layer: door
    parts: {leaf: {material: wood_door}, frame: {material: painted_metal}}
  door_interior_open:
    generator: door
    params: {width: 0.9, height: 2.1, frame_depth: 0.16, open_deg: 88}
    layer: door
    parts: {leaf: {material: wood_door}, frame: {material: painted_metal}}
  door_glass:
    generator: door
    params: {width: 1.0, height: 2.2, frame_depth: 0.32, style: glass}
    layer: door
    parts: {leaf: {material: glass}, frame: {material: steel}}
  potted_plant:
    generator: potted_plant
    params: {height: 1.2, seed: 66}
    layer: vegetation
    parts: {pot: {material: ceramic}, foliage: {material: leaves}}
  ceiling_light:
    generator: box
    params: {size: [1.2, 0.6, 0.04]}
    layer: ceiling
    material: light_panel
