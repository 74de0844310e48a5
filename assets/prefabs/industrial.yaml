# Industrial equipment: racks (frame: rack, goods: crate), machines, crates and pallets,
# columns, conveyors, roller doors.
description: industrial equipment
prefabs:
  rack_2bay:
    generator: rack
    params: {bays: 2, height: 6.0, levels: 4, fill: 0.7, seed: 71}
    parts:
      frame: {layer: rack, material: rack_orange}
      load: {layer: crate, material: cardboard}
  rack_3bay:
    generator: rack
    params: {bays: 3, height: 7.5, levels: 5, fill: 0.6, seed: 72}
    parts:
      frame: {layer: rack, material: rack_blue}
      load: {layer: crate, material: cardboard}
  rack_3bay_b:
    generator: rack
    params: {bays: 3, height: 7.5, levels: 5, fill: 0.8, seed: 73}
    parts:
      frame: {layer: rack, material: rack_blue}
      load: {layer: crate, material: crate_wood}
  machine_cnc:
    generator: machine
    params: {kind: cnc, width: 3.0, depth: 2.0, height: 2.4, seed: 74}
    layer: machine
    material: machine_green
  machine_press:
    generator: machine
    params: {kind: press, width: 3.0, depth: 2.2, height: 4.5, seed: 75}
    layer: machine
    material: machine_grey
  machine_lathe:
    generator: machine
    params: {kind: lathe, width: 4.0, depth: 1.5, height: 1.9, seed: 76}
    layer: machine
    material: machine_green
  machine_robot:
    generator: machine
    params: {kind: robot, width: 4.0, depth: 4.0, seed: 77}
    layer: machine
    parts:
      main: {material: safety_yellow}
      guard: {layer: fence, material: steel}
  machine_tank:
    generator: machine
    params: {kind: tank, width: 2.4, depth: 2.4, height: 4.0, seed: 78}
    layer: machine
    material: steel
  crate_wood:
    generator: crate
    params: {size: [1.2, 1.0, 0.9], style: wood}
    layer: crate
    material: crate_wood
  crate_wood_small:
    generator: crate
    params: {size: [0.8, 0.6, 0.6], style: wood}
    layer: crate
    material: crate_wood
  carton:
    generator: crate
    params: {size: [0.6, 0.4, 0.4], style: box}
    layer: crate
    material: cardboard
  pallet_load:
    generator: crate
    params: {size: [1.2, 1.0, 1.3], style: pallet, seed: 79}
    layer: crate
    material: cardboard
  column_steel:
    generator: column
    params: {shape: ibeam, size: 0.45, height: 10.0}
    layer: column
    material: steel_blue
  column_steel_guarded:
    generator: column
    params: {shape: ibeam, size: 0.45, height: 10.0, guard: true}
    layer: column
    parts: {main: {material: steel_blue}, guard: {material: safety_yellow}}
  column_concrete:
    generator: column
    params: {shape: square, size: 0.5, height: 3.0}
    layer: column
    material: concrete
  conveyor_10m:
    generator: conveyor
    params: {length: 10.0, load: 10, seed: 80}
    layer: machine
    parts:
      frame: {material: steel}
      belt: {material: rubber_belt}
      load: {layer: crate, material: cardboard}
  door_roller:
    generator: door
    params: {width: 4.0, height: 4.5, style: roller, frame_depth: 0.3}
    layer: door
    material: corrugated_metal
