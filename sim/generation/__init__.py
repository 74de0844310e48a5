"""The machinery behind :mod:`sim.generate` (the public API: ``generate``, ``generate_placerec``).

A run is a :class:`~sim.generation.plan.Plan` built deterministically from the arguments, then
executed. Modules, in the order data flows through them:

- :mod:`sim.generation.inputs` -- argument checks and loading (scene, rig, capture rules, seeds,
  ``--workers``, ``--format``)
- :mod:`sim.generation.plan` -- :class:`Plan` (header + one job per frame) and its contexts and jobs
- :mod:`sim.generation.drive` -- drive-mode jobs: route, vehicle, capture schedule
- :mod:`sim.generation.plan_generate` -- the plan of ``generate`` (random, drive, poses modes)
- :mod:`sim.generation.plan_placerec` -- the plan of ``generate-placerec`` (one sequence per traversal)
- :mod:`sim.generation.frames` -- make frames: cast/render a chunk, encode each frame's files
- :mod:`sim.generation.execute` -- the executors: serial (encoding threads) or Ray
  (:mod:`sim.distributed`); this process is the one writer

This package imports nothing at import time (``import sim`` stays light).
"""
