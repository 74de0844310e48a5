"""Built-in scenes: factory functions registered with :func:`sim.register_scene`, plus YAML files."""
from . import factory, office, park, town  # noqa: F401
