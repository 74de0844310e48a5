# Parked/static cars pointing along +x. Parts: body (layer car), windows (layer car, glass
# material: they belong to the vehicle class), wheels (layer wheel). Scenes recolour bodies per
# instance with part_materials: {body: car_paint_*}.
description: vehicles
prefabs:
  car_sedan:
    generator: car
    params: {style: sedan, length: 4.6, width: 1.8, height: 1.45}
    layer: car
    parts: &car_parts
      body: {layer: car, material: car_paint_red}
      windows: {layer: car, material: tinted_glass}
      wheels: {layer: wheel, material: tyre}
  car_hatchback:
    generator: car
    params: {style: hatchback, length: 4.0, width: 1.75, height: 1.48}
    layer: car
    parts:
      body: {layer: car, material: car_paint_blue}
      windows: {layer: car, material: tinted_glass}
      wheels: {layer: wheel, material: tyre}
  car_suv:
    generator: car
    params: {style: suv, length: 4.7, width: 1.9, height: 1.75, wheel_radius: 0.36, clearance: 0.2}
    layer: car
    parts:
      body: {layer: car, material: car_paint_silver}
      windows: {layer: car, material: tinted_glass}
      wheels: {layer: wheel, material: tyre}
  car_van:
    generator: car
    params: {style: van, length: 5.1, width: 2.0, height: 2.15, wheel_radius: 0.34, clearance: 0.2}
    layer: car
    parts:
      body: {layer: car, material: car_paint_white}
      windows: {layer: car, material: tinted_glass}
      wheels: {layer: wheel, material: tyre}
