"""Camera renderer choice: MuJoCo passes for everything, or MuJoCo RGB + ray-cast labels/depth.

Kept out of ``sim.backends/__init__`` so that the ray-caster registry there does not import the
renderers (which import ``sim.backends.gl``): no import cycle through the package.
"""
from __future__ import annotations

from ..errors import ConfigError
from ..scene import Scene


def get_camera_renderer(scene: Scene, spec, appearance=None, *, labels: str | None = None, caster=None,
                        backend: str = "auto", device=None, **render_kw):
    """The camera renderer for ``spec``: ``labels`` (default ``spec.labels``) ``"render"`` ->
    :class:`~sim.backends.mujoco_render.MujocoRenderer` (RGB, labels and depth from OpenGL passes);
    ``"raycast"`` -> :class:`~sim.backends.camera_raycast.RaycastCamera` (labels and depth ray
    cast on ``caster``, by default the scene's cached caster for ``backend``/``device``; RGB
    from one MuJoCo pass). Both have ``render(poses, rgb=, segmentation=, depth=) -> Frames``."""
    mode = getattr(spec, "labels", "render") if labels is None else labels
    if mode == "raycast":
        from .camera_raycast import RaycastCamera

        return RaycastCamera(scene, spec, appearance, caster=caster, backend=backend, device=device, **render_kw)
    if mode != "render":
        raise ConfigError(None, "labels", f"expected 'render' or 'raycast', got {mode!r}")
    from .mujoco_render import MujocoRenderer

    return MujocoRenderer(scene, spec, appearance, **render_kw)
