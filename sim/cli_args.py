"""Turning CLI arguments into library objects, shared by :mod:`sim.cli` and the command modules
that register sub-commands (:mod:`sim.capture.cli_commands`), so neither imports the other."""
from __future__ import annotations

from pathlib import Path

from .errors import ConfigError


def lidar_spec_arg(args):
    """The LidarSpec of ``--sensor`` (preset or YAML) with ``--columns`` / ``--resolution`` / ``--noise``;
    a bad value names the flag it came from."""
    from .sensors import lidar_preset, load_lidar_yaml

    s = args.sensor
    if s.endswith((".yaml", ".yml")) or Path(s).is_file():
        return load_lidar_yaml(s)
    opts = {}
    if getattr(args, "columns", None):
        opts["columns"] = args.columns
    if getattr(args, "resolution", None):
        opts["resolution_deg"] = args.resolution
    try:
        return lidar_preset(s, noise=bool(getattr(args, "noise", False)), **opts)
    except ConfigError as e:  # name the flag the value came from: --columns, --resolution or --sensor
        if e.source is not None or str(e.field).isupper():
            raise
        flag = {"columns": "--columns", "resolution_deg": "--resolution"}.get(str(e.field), "--sensor")
        given = {"--columns": getattr(args, "columns", None), "--resolution": getattr(args, "resolution", None)}
        if given.get(flag, s) is None:
            flag = "--sensor"
        raise ConfigError(None, flag, e.problem) from None
