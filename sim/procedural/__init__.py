"""Procedural mesh generators (registered with :func:`sim.assets.generator`)."""
from . import primitives  # noqa: F401
from . import terrain, roads, buildings, vegetation, street, indoor, industrial  # noqa: F401,E401
