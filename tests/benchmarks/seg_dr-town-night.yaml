# dr-town with night added to the sun/sky randomizer's time of day (a quarter of the frames, the
# other three in dr-town's 1:3:1). Candidate of issue 15 segmentation, chosen on validation: the
# error analysis (tests/benchmarks/seg_errors.py) shows sim-only models calling ~86% of the dark
# night sky "tree" on the stand-in real domain, and dr-town draws no night.
extends: dr-town-v1
name: dr-town-night
randomizers:
  sun_sky:
    params:
      time_of_day: {categorical: [dawn, noon, dusk, night], weights: [1.0, 3.0, 1.0, 1.6667]}
