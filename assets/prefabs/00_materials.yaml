# Shared materials of the built-in prefab library (loaded first: files load in name order).
# color: RGBA in [0, 1]; reflectivity: LiDAR reflectivity in [0, 1] (fraction of laser power
# returned at normal incidence, ~905 nm); texture: a procedural texture name for renderers.
description: shared materials
materials:
  # ground and roads
  grass:          {color: [0.30, 0.52, 0.22, 1], reflectivity: 0.40, texture: grass, texture_scale: 0.5}
  soil:           {color: [0.42, 0.33, 0.24, 1], reflectivity: 0.25, texture: noise}
  gravel:         {color: [0.62, 0.58, 0.50, 1], reflectivity: 0.32, texture: gravel, texture_scale: 2.0}
  asphalt:        {color: [0.22, 0.22, 0.24, 1], reflectivity: 0.10, texture: asphalt, texture_scale: 0.5}
  road_paint:     {color: [0.95, 0.95, 0.92, 1], reflectivity: 0.65, texture: null}
  paving:         {color: [0.68, 0.66, 0.62, 1], reflectivity: 0.35, texture: paving, texture_scale: 2.0}
  concrete:       {color: [0.62, 0.62, 0.60, 1], reflectivity: 0.35, texture: concrete}
  # buildings
  brick:          {color: [0.62, 0.30, 0.22, 1], reflectivity: 0.30, texture: brick, texture_scale: 4.0}
  plaster_cream:  {color: [0.88, 0.83, 0.70, 1], reflectivity: 0.55, texture: plaster}
  plaster_white:  {color: [0.92, 0.92, 0.90, 1], reflectivity: 0.60, texture: plaster}
  plaster_grey:   {color: [0.70, 0.71, 0.72, 1], reflectivity: 0.45, texture: plaster}
  facade_panel:   {color: [0.55, 0.57, 0.60, 1], reflectivity: 0.45, texture: null}
  glass:          {color: [0.55, 0.70, 0.80, 0.45], reflectivity: 0.05, texture: null}
  tinted_glass:   {color: [0.25, 0.38, 0.45, 0.6], reflectivity: 0.05, texture: null}
  roof_tiles:     {color: [0.58, 0.24, 0.17, 1], reflectivity: 0.25, texture: roof_tiles, texture_scale: 3.0}
  roof_slate:     {color: [0.30, 0.32, 0.36, 1], reflectivity: 0.20, texture: roof_tiles, texture_scale: 3.0}
  roof_membrane:  {color: [0.35, 0.35, 0.36, 1], reflectivity: 0.15, texture: noise}
  wood_door:      {color: [0.45, 0.28, 0.15, 1], reflectivity: 0.30, texture: wood}
  metal_door:     {color: [0.40, 0.45, 0.50, 1], reflectivity: 0.45, texture: null}
  # vegetation
  bark:           {color: [0.36, 0.27, 0.19, 1], reflectivity: 0.20, texture: bark, texture_scale: 2.0}
  birch_bark:     {color: [0.88, 0.87, 0.82, 1], reflectivity: 0.45, texture: birch_bark, texture_scale: 2.0}
  leaves:         {color: [0.28, 0.48, 0.18, 1], reflectivity: 0.42, texture: leaves, texture_scale: 1.0}
  leaves_light:   {color: [0.45, 0.62, 0.25, 1], reflectivity: 0.48, texture: leaves, texture_scale: 1.0}
  needles:        {color: [0.16, 0.32, 0.18, 1], reflectivity: 0.30, texture: leaves, texture_scale: 2.0}
  shrub:          {color: [0.24, 0.42, 0.17, 1], reflectivity: 0.38, texture: leaves, texture_scale: 2.0}
  # vehicles
  car_paint_red:    {color: [0.70, 0.08, 0.08, 1], reflectivity: 0.50, texture: null}
  car_paint_blue:   {color: [0.10, 0.22, 0.55, 1], reflectivity: 0.45, texture: null}
  car_paint_white:  {color: [0.92, 0.92, 0.92, 1], reflectivity: 0.60, texture: null}
  car_paint_silver: {color: [0.70, 0.72, 0.74, 1], reflectivity: 0.55, texture: null}
  car_paint_black:  {color: [0.06, 0.06, 0.07, 1], reflectivity: 0.30, texture: null}
  car_paint_green:  {color: [0.15, 0.35, 0.20, 1], reflectivity: 0.45, texture: null}
  tyre:             {color: [0.08, 0.08, 0.08, 1], reflectivity: 0.08, texture: null}
  # street furniture
  steel:            {color: [0.60, 0.62, 0.65, 1], reflectivity: 0.55, texture: null}
  painted_metal:    {color: [0.30, 0.32, 0.30, 1], reflectivity: 0.40, texture: null}
  sign_white_retro: {color: [0.95, 0.95, 0.95, 1], reflectivity: 0.92, texture: null}
  sign_red_retro:   {color: [0.80, 0.08, 0.08, 1], reflectivity: 0.88, texture: null}
  sign_blue_retro:  {color: [0.08, 0.25, 0.65, 1], reflectivity: 0.85, texture: null}
  sign_yellow_retro: {color: [0.95, 0.80, 0.10, 1], reflectivity: 0.90, texture: null}
  sign_green_retro: {color: [0.05, 0.45, 0.25, 1], reflectivity: 0.85, texture: null}
  lamp_glass:       {color: [0.95, 0.95, 0.85, 0.8], reflectivity: 0.20, texture: null}
  bench_wood:       {color: [0.55, 0.38, 0.22, 1], reflectivity: 0.32, texture: wood}
  clothing:         {color: [0.25, 0.28, 0.40, 1], reflectivity: 0.35, texture: null}
  clothing_red:     {color: [0.65, 0.15, 0.15, 1], reflectivity: 0.40, texture: null}
  clothing_light:   {color: [0.75, 0.72, 0.65, 1], reflectivity: 0.50, texture: null}
  stone:            {color: [0.58, 0.56, 0.52, 1], reflectivity: 0.35, texture: stone}
  fence_wood:       {color: [0.60, 0.50, 0.36, 1], reflectivity: 0.35, texture: wood}
  # indoor
  carpet:           {color: [0.38, 0.40, 0.45, 1], reflectivity: 0.25, texture: carpet, texture_scale: 4.0}
  floor_tiles:      {color: [0.78, 0.76, 0.72, 1], reflectivity: 0.45, texture: checker, texture_scale: 1.67}
  ceiling_tiles:    {color: [0.93, 0.93, 0.91, 1], reflectivity: 0.70, texture: checker, texture_scale: 1.67}
  light_panel:      {color: [1.00, 1.00, 0.97, 1], reflectivity: 0.60, texture: null}
  drywall:          {color: [0.90, 0.89, 0.86, 1], reflectivity: 0.65, texture: null}
  laminate:         {color: [0.72, 0.62, 0.48, 1], reflectivity: 0.40, texture: wood}
  desk_white:       {color: [0.90, 0.90, 0.88, 1], reflectivity: 0.60, texture: null}
  fabric:           {color: [0.18, 0.22, 0.30, 1], reflectivity: 0.20, texture: fabric}
  plastic_black:    {color: [0.08, 0.08, 0.09, 1], reflectivity: 0.10, texture: null}
  books:            {color: [0.55, 0.30, 0.25, 1], reflectivity: 0.35, texture: books}
  ceramic:          {color: [0.75, 0.45, 0.30, 1], reflectivity: 0.40, texture: null}
  # industrial
  concrete_floor:   {color: [0.58, 0.58, 0.56, 1], reflectivity: 0.35, texture: concrete, texture_scale: 0.5}
  floor_paint_yellow: {color: [0.95, 0.80, 0.10, 1], reflectivity: 0.60, texture: null}
  corrugated_metal: {color: [0.72, 0.74, 0.76, 1], reflectivity: 0.50, texture: corrugated, texture_scale: 5.0}
  rack_orange:      {color: [0.90, 0.45, 0.08, 1], reflectivity: 0.50, texture: null}
  rack_blue:        {color: [0.10, 0.25, 0.55, 1], reflectivity: 0.40, texture: null}
  machine_green:    {color: [0.35, 0.55, 0.45, 1], reflectivity: 0.45, texture: null}
  machine_grey:     {color: [0.55, 0.57, 0.58, 1], reflectivity: 0.45, texture: null}
  safety_yellow:    {color: [0.95, 0.78, 0.05, 1], reflectivity: 0.65, texture: null}
  crate_wood:       {color: [0.70, 0.55, 0.35, 1], reflectivity: 0.33, texture: wood}
  cardboard:        {color: [0.65, 0.50, 0.32, 1], reflectivity: 0.38, texture: null}
  rubber_belt:      {color: [0.10, 0.10, 0.10, 1], reflectivity: 0.08, texture: null}
  steel_blue:       {color: [0.20, 0.30, 0.45, 1], reflectivity: 0.40, texture: null}
