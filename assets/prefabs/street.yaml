# Street furniture: lamps, signs (panels are retroreflective), traffic lights, benches,
# people, fences, walls, bollards. Signs face -y.
description: street furniture
prefabs:
  street_lamp:
    generator: street_lamp
    params: {height: 6.0, arm: 1.4}
    layer: pole
    parts:
      pole: {material: painted_metal}
      lamp: {material: lamp_glass}
  street_lamp_double:
    generator: street_lamp
    params: {height: 8.0, arm: 1.8, heads: 2, pole_radius: 0.11}
    layer: pole
    parts:
      pole: {material: steel}
      lamp: {material: lamp_glass}
  park_lamp:
    generator: street_lamp
    params: {height: 3.8, arm: 0.5, pole_radius: 0.06}
    layer: pole
    parts:
      pole: {material: painted_metal}
      lamp: {material: lamp_glass}
  traffic_light:
    generator: traffic_light
    params: {pole_height: 3.2}
    parts:
      pole: {layer: pole, material: painted_metal}
      head: {layer: sign, material: plastic_black}
  sign_stop:
    generator: sign
    params: {shape: octagon, size: [0.75, 0.75]}
    parts: {pole: {layer: pole, material: steel}, panel: {layer: sign, material: sign_red_retro}}
  sign_yield:
    generator: sign
    params: {shape: triangle, size: [0.9, 0.8]}
    parts: {pole: {layer: pole, material: steel}, panel: {layer: sign, material: sign_white_retro}}
  sign_speed:
    generator: sign
    params: {shape: circle, size: [0.6, 0.6]}
    parts: {pole: {layer: pole, material: steel}, panel: {layer: sign, material: sign_white_retro}}
  sign_priority:
    generator: sign
    params: {shape: diamond, size: [0.7, 0.7]}
    parts: {pole: {layer: pole, material: steel}, panel: {layer: sign, material: sign_yellow_retro}}
  sign_parking:
    generator: sign
    params: {shape: rect, size: [0.6, 0.6]}
    parts: {pole: {layer: pole, material: steel}, panel: {layer: sign, material: sign_blue_retro}}
  sign_street_name:
    generator: sign
    params: {shape: rect, size: [0.9, 0.22], pole_height: 2.6}
    parts: {pole: {layer: pole, material: steel}, panel: {layer: sign, material: sign_green_retro}}
  sign_info_board:
    generator: sign
    params: {shape: rect, size: [1.2, 0.8], pole_height: 1.0, pole_radius: 0.05, thickness: 0.05}
    parts: {pole: {layer: pole, material: painted_metal}, panel: {layer: sign, material: fence_wood}}
  bench:
    generator: bench
    params: {length: 1.8}
    layer: bench
    parts: {seat: {material: bench_wood}, frame: {material: painted_metal}}
  bench_backless:
    generator: bench
    params: {length: 2.0, back: false}
    layer: bench
    parts: {seat: {material: bench_wood}, frame: {material: steel}}
  person_a:
    generator: person
    params: {height: 1.78, seed: 51}
    layer: person
    material: clothing
  person_b:
    generator: person
    params: {height: 1.65, build: 0.9, seed: 52}
    layer: person
    material: clothing_red
  person_c:
    generator: person
    params: {height: 1.85, build: 1.1, stride: 0.5, seed: 53}
    layer: person
    material: clothing_light
  fence_rail_5m:
    generator: fence
    params: {length: 5.0, height: 1.1, style: rail}
    layer: fence
    material: fence_wood
  fence_picket_5m:
    generator: fence
    params: {length: 5.0, height: 1.0, style: picket}
    layer: fence
    material: plaster_white
  fence_mesh_5m:
    generator: fence
    params: {length: 5.0, height: 2.0, style: mesh, post_spacing: 2.5}
    layer: fence
    material: steel
  wall_garden_5m:
    generator: wall
    params: {length: 5.0, height: 1.2, thickness: 0.3}
    layer: wall
    material: stone
  bollard:
    generator: bollard
    layer: pole
    material: painted_metal
