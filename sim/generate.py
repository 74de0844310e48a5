"""Dataset generation: the library functions behind ``simgen generate`` and ``generate-placerec``.

- :func:`generate` -- ``mode="random"``: every frame's rig pose drawn under capture rules
  (:mod:`sim.capture.rules`); ``mode="drive"``: a vehicle drives a route and captures at a
  constant time or distance interval (:mod:`sim.capture.vehicle`).
- :func:`generate_placerec` -- N traversals of one route under changed conditions
  (:mod:`sim.capture.traversals`), one dataset with one sequence per traversal.

Both write the dataset folder of :mod:`sim.io.dataset` (resumable: re-running the same call skips
finished frames). Randomness: each frame's pose sample and sensor noise depend only on
``(seed, frame index)`` (LiDAR noise is keyed by the sensor seed and the frame index through the
caster's ``pose_offset``), so frames may be produced in any order or in shards, and a resumed
run is byte-identical to an uninterrupted one.

A run is a :class:`Plan` (header, one job per frame, pose sampler, motion distortion, the
statistics function; built deterministically from the arguments) and an executor: in this
process (casting/rendering a chunk of frames while a thread pool encodes and writes the last
one), or, with ``workers > 1``, Ray actors (:mod:`sim.distributed`) that each build the same
plan, make chunks with the same :func:`run_chunk` and send the encoded bytes back to this
process, the one writer. Both give the same bytes.

The plan and its executors live in :mod:`sim.generation` (inputs, plan, drive, plan_generate,
plan_placerec, frames, execute); every name they define stays importable from here.
"""
from __future__ import annotations

from pathlib import Path

# the package's names, re-exported (callers, tests and benchmarks import them from here)
from .generation.drive import _drive_jobs, _drive_setup, _drive_stats
from .generation.execute import _execute, _run_serial, _write_jobs, _write_scenario, build_plan
from .generation.frames import _camera_files, _cast_chunk, _prepare, encode_frame, encode_workers, run_chunk
from .generation.inputs import (_check_frames, _check_workers, _frame_format, _portable_scene, _rig, _scene,
                                _scene_json, default_rules, load_rules, sensor_seed)
from .generation.plan import Plan, _Context, _Job
from .generation.plan_generate import _plan_generate
from .generation.plan_placerec import _plan_placerec

__all__ = ["generate", "generate_placerec", "default_rules", "sensor_seed", "load_rules"]


def generate(scene, mode: str = "random", rig=None, frames: int | None = 10, out: str | Path = "out/dataset",
             seed: int = 0, *, scene_seed: int = 0, rules=None, route=None, vehicle: dict | None = None,
             capture=None, laps: float = 1.0, motion_distortion: bool = False, distortion_groups: int = 64,
             appearance=None, backend: str = "auto", overwrite: bool = False, progress: bool = True,
             kitti: bool = False, batch: int = 8, workers: int = 1, ray_address: str | None = None,
             gpus_per_worker: float = 0.0, scenario=None, disable=None, poses=None,
             frame_format: str = "v1", outputs=(), labelers=None) -> Path:
    """Generate a dataset (see the module docstring) and return its folder.

    scene: a :class:`~sim.scene.Scene`, a built-in scene name or a scene YAML (loaded with
    ``scene_seed``). rig: a :class:`~sim.capture.rig.Rig`, a rig YAML path or mapping (default:
    OS1-64 + a 640x480 camera, :func:`~sim.capture.rig.default_rig`). frames: frames to write
    (drive: the first N captures; None = the whole drive). seed: the capture seed (poses, noise).
    random mode: ``rules`` (:class:`~sim.capture.rules.CaptureRules`, YAML path or mapping;
    default :func:`default_rules`). drive mode: ``route`` (a scene route name or a waypoint file;
    default the scene's ``loop``), ``vehicle`` (:class:`~sim.capture.vehicle.VehicleParams`
    fields, over the rig's), ``capture`` (:class:`~sim.capture.vehicle.CaptureSchedule` or
    ``{mode, interval, offset}``), ``laps``, ``motion_distortion`` (LiDAR columns cast from
    their own timestamps, in ``distortion_groups`` groups). ``appearance``: a camera
    :class:`~sim.sensors.camera.Appearance` (default neutral), or ``"random"``: a new seeded look
    every frame (time of day, sun, colours; from ``(seed, frame)``). ``kitti``: also write the KITTI
    odometry layout into ``out/kitti``. ``batch``: frames cast/rendered together.
    ``workers``: Ray worker processes (more than 1, or any ``ray_address`` / ``gpus_per_worker``:
    the run goes through :mod:`sim.distributed`, the ``distributed`` extra; the files are the
    same bytes as a serial run's). ``ray_address``: an existing Ray cluster (default: a local one
    started for the run; ``"local"`` likewise). ``gpus_per_worker``: GPUs Ray gives each worker.
    ``scenario``: domain randomization (:mod:`sim.randomize`): a scenario file, a built-in name
    (``dr-town``, ``neutral-town``), a mapping or a :class:`~sim.randomize.scenario.Scenario`;
    ``disable``: groups or randomizer names to leave out. Every frame record gets its ``draws``
    and the resolved scenario is written to ``out/scenario.yaml``.
    poses mode: ``poses`` = a trajectory file (:func:`sim.io.pose_files.read_pose_file`: KITTI
    3x4 rows, TUM or CSV), a :class:`~sim.io.pose_files.PoseFile` or an (N, 4, 4) array of
    world_from_rig poses; frame k is captured at pose k exactly (``frames``: the first N).
    ``frame_format``: ``"v1"`` (float .npy panoramas, points.bin, previews) or ``"compact"``
    (:mod:`sim.io.compact`: quantised zstd containers, points derived on read) with the extra
    products in ``outputs`` (LiDAR: points, float, images, vis; camera: float-depth); any
    executor (``workers``) makes the same bytes. The CLI's default is compact; this function's
    stays v1.
    ``labelers``: the :mod:`sim.labelers` to run (names or ``"a,b"``; None = all, ``"none"`` / ``[]``
    = no labels.json), recorded in ``dataset.json["labelers"]``.
    """
    _check_workers(workers, ray_address, gpus_per_worker)
    fmt = _frame_format(frame_format, outputs)
    from .labelers import parse_labelers
    labelers = parse_labelers(labelers)
    plan = _plan_generate(scene, mode, rig, frames, seed, scene_seed=scene_seed, rules=rules, route=route,
                          vehicle=vehicle, capture=capture, laps=laps, motion_distortion=motion_distortion,
                          distortion_groups=distortion_groups, appearance=appearance, backend=backend, batch=batch,
                          scenario=scenario, disable=disable, poses=poses, frame_format=fmt, labelers=labelers,
                          progress=progress)
    out = _execute(plan, out, overwrite=overwrite, progress=progress, workers=workers, ray_address=ray_address,
                   gpus_per_worker=gpus_per_worker)
    _write_scenario(plan, out)
    if kitti:
        from .io.dataset import export_kitti
        export_kitti(out)
    return out



def generate_placerec(scene, traversals=("train", "gallery", "q1", "q2", "q3"), out: str | Path = "out/placerec",
                      *, rig=None, route=None, vehicle: dict | None = None, capture=None,
                      frames: int | None = None, seed: int = 0, scene_seed: int = 0, laps: float = 1.0,
                      pose_error=None, motion_distortion: bool = False, distortion_groups: int = 64,
                      backend: str = "auto", overwrite: bool = False, progress: bool = True,
                      kitti: bool = False, batch: int = 8, workers: int = 1, ray_address: str | None = None,
                      gpus_per_worker: float = 0.0, scenario=None, disable=None, frame_format: str = "v1",
                      outputs=(), labelers=None) -> Path:
    """A place-recognition dataset: one sequence per traversal of the same route.

    traversals: names (conditions from :func:`~sim.capture.traversals.default_traversals`), a list
    of :class:`~sim.capture.traversals.Traversal`, or mappings/a YAML path with ``traversals:``.
    frames: the most frames per traversal (None = the whole drive). pose_error: a
    :class:`~sim.capture.traversals.PoseErrorModel` (or mapping) applied to every traversal after
    the first when traversals are given by name. Other arguments as :func:`generate` (drive mode;
    ``workers``, ``ray_address``, ``gpus_per_worker``: distributed generation). ``scenario`` /
    ``disable``: domain randomization as in :func:`generate`; scope ``traversal`` draws once per
    traversal (on top of its own conditions), ``iteration``/``dataset`` once for all traversals.
    ``frame_format`` / ``outputs`` / ``labelers``: as :func:`generate`.
    """
    _check_workers(workers, ray_address, gpus_per_worker)
    fmt = _frame_format(frame_format, outputs)
    from .labelers import parse_labelers
    labelers = parse_labelers(labelers)
    plan = _plan_placerec(scene, traversals, rig=rig, route=route, vehicle=vehicle, capture=capture, frames=frames,
                          seed=seed, scene_seed=scene_seed, laps=laps, pose_error=pose_error,
                          motion_distortion=motion_distortion, distortion_groups=distortion_groups, backend=backend,
                          batch=batch, scenario=scenario, disable=disable, frame_format=fmt, labelers=labelers,
                          progress=progress)
    out = _execute(plan, out, overwrite=overwrite, progress=progress, workers=workers, ray_address=ray_address,
                   gpus_per_worker=gpus_per_worker)
    _write_scenario(plan, out)
    if kitti:
        from .io.dataset import export_kitti
        export_kitti(out)
    return out

