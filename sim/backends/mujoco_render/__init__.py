"""Camera rendering with MuJoCo: RGB, semantic and instance segmentation, and depth.

A :class:`~sim.scene.Scene` is compiled once into a static MuJoCo model (:func:`compile_scene`,
cached per scene content and texture size) and rendered with MuJoCo's OpenGL renderer through
:class:`MujocoRenderer`. The renderer reads the scene and never mutates it.

Model. One mesh asset per (prefab, part, instance scale): the part's vertices in the *prefab*
frame times the instance scale, so all equally scaled instances of a prefab share their assets;
one geom per (instance, part) in the world body, placed at the instance pose (rigid), with
``contype = conaffinity = 0`` (no physics). Instances whose pose is not rigid get their own
world-frame asset. MuJoCo re-centres each mesh to its inertial frame and compensates in the geom
pose, so the rendered triangles are exactly :meth:`Scene.world_mesh`'s (tested). Textured
materials get box-projected texture coordinates (``texture_scale`` repeats per metre, in the
prefab frame) unless the mesh brings its own ``uv``. Per geom the model keeps its layer id,
instance id and material: :attr:`CompiledScene.geom_layer` / ``geom_instance``.

Textures. ``Material.texture`` names a procedural texture (:data:`TEXTURE_NAMES`: ``checker``,
``brick``, ``grass``, ``asphalt``, ``concrete``, ``wood``, ``tiles``, ``roof_tiles``, ``paving``,
``gravel``, ``stone``, ``plaster``, ``bark``, ``birch_bark``, ``leaves``, ``fabric``, ``carpet``,
``books``, ``corrugated``, ``metal``, ``sand``, ``noise``; ``texture_size`` pixels square), or an
image file (``.png``/``.jpg``; relative paths resolve against the scene's ``source`` folder and
the assets folder). Other names render with a seeded ``noise`` texture. Textures are near-white
patterns multiplied by the material colour; each has three variants (index 0 canonical) between
which :class:`~sim.sensors.camera.Appearance` may swap.

Frames. Per pose up to two OpenGL passes: a lit pass (RGB) and a flat-colour segmentation pass
whose colour buffer carries the labels and whose depth buffer gives the depth. Labels: each
scene geom's MuJoCo ``segid`` is set so that the id colour *is* the label -- red/green = instance
id (16 bits), blue = layer id (8 bits) -- when all layer ids are <= 255 and instance ids <= 65535;
otherwise the colour is the geom index + 1 and numpy looks the labels up. Multisampling is off
(``offsamples = 0``), so no pixel blends two ids. Depth is read from the float depth buffer
(MuJoCo's reversed-Z projection) and converted to metres along the optical axis; 0 where nothing
lies within ``far``. Back faces are not culled (the LiDAR ray caster hits both sides too).
A camera spec with ``labels="raycast"`` skips the label pass: :mod:`sim.backends.camera_raycast`
casts labels and depth on the LiDAR's ray caster and asks this renderer for RGB only.

Sky. In the RGB pass MuJoCo draws its skybox as a cylinder of radius ``0.7 x frustum far``
around the camera; the RGB pass therefore uses ``far / 0.7`` so that geometry up to ``far``
shows in RGB like in the labels (beyond about ``far`` it fades into the sky).

Speed. The scene's geoms are handed to MuJoCo once (``mjv_updateScene``); per pose only the
camera changes, and (``cull=True``) only the geoms whose bounding sphere meets the view frustum
are drawn. Labels and depth are read with ``mjr_readPixels`` into reused buffers and decoded with
numpy (no per-frame Python loop over geoms). ``tiles`` renders several poses into one offscreen
buffer per readback; :class:`RendererPool` runs several renderers (one GL context each) in
threads -- MuJoCo releases the GIL while it renders.

Usage::

    from sim.backends.mujoco_render import MujocoRenderer
    from sim.sensors.camera import Appearance, camera_preset

    with MujocoRenderer(scene, camera_preset("rgb-640x480"), Appearance.from_seed(3)) as r:
        frames = r.render(poses)          # (N, 4, 4) world_from_camera, x forward, y left, z up
    frames.rgb, frames.semantic, frames.instance, frames.depth

GL. :mod:`sim.backends.gl` picks EGL/OSMesa before mujoco is imported. Each renderer owns one GL
context and is used from one thread at a time; :meth:`MujocoRenderer.close` (or ``with``) frees
it, and renderers still open at interpreter exit are closed before the EGL display goes away.
"""
from __future__ import annotations

from .mjcf import compile_scene, scene_fingerprint
from .renderer import MujocoRenderer, RendererPool, render
from .tables import CompiledScene
from .textures import IMAGE_SUFFIXES, N_TEXTURE_VARIANTS, TEXTURE_NAMES, procedural_texture

__all__ = ["CompiledScene", "IMAGE_SUFFIXES", "MujocoRenderer", "N_TEXTURE_VARIANTS", "RendererPool", "TEXTURE_NAMES",
           "compile_scene", "procedural_texture", "render", "scene_fingerprint"]
