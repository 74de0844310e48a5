"""Built-in scenes: factory functions registered with :func:`sim.register_scene`, plus YAML files."""
