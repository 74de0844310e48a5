"""Procedural mesh generators (registered with :func:`sim.assets.generator`)."""
from . import primitives  # noqa: F401
