# Place-recognition traversals of the town loop with increasing change (train, gallery, 3 queries).
traversals:
  - name: train                  # the baseline drive
  - name: gallery                # same conditions, a small lane offset
    lane_offset_m: 0.3
  - name: q1_same                # same conditions as the gallery (new sensor noise only)
    lane_offset_m: 0.0
    speed_scale: 0.9
  - name: q2_moved               # other lane position, a third of the parked cars/people moved
    lane_offset_m: -1.0
    speed_scale: 1.1
    objects: {move_fraction: 0.3, remove_fraction: 0.1, add: 5}
  - name: q3_changed             # far lane position, half the objects changed, rain
    lane_offset_m: 1.5
    speed_scale: 1.2
    rain: 0.5
    objects: {move_fraction: 0.5, remove_fraction: 0.25, add: 10}
