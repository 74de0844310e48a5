"""The built-in randomizers, one module per group; importing this package registers them in
:data:`sim.randomize.base.RANDOMIZERS` (adding one: a module with a ``@register`` class and one
line here)."""
from . import appearance, camera, lidar, lighting, placement, shape, traversal  # noqa: F401
