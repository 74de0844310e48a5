"""Property-based fuzzing of every config loader (issue 14): damaged scene, LiDAR, rig,
capture-rules, training and scenario configs either load or raise the one ConfigError -- nothing else
escapes. A bounded number of examples runs here; tests/benchmarks/fuzz_configs.py runs many more.
"""
from __future__ import annotations

import pytest
import yaml
from hypothesis import HealthCheck, given, settings

from _config_fuzz import LOADERS, damaged, run_one

EXAMPLES = {"scene": 30, "lidar": 30, "lidar-list": 20, "rig": 30, "rules": 30, "placerec": 25, "seg": 25,
            "scenario": 30}


@pytest.mark.parametrize("loader", list(LOADERS))
def test_base_config_loads(loader):
    """The undamaged base of each loader is valid (so refusals below come from the damage)."""
    assert run_one(loader, yaml.safe_dump(LOADERS[loader][0], sort_keys=False)) == "loaded"


@pytest.mark.parametrize("loader", list(LOADERS))
def test_damaged_configs_load_or_refuse(loader):
    seen = {"loaded": 0, "refused": 0}

    @settings(max_examples=EXAMPLES[loader], deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(damaged(LOADERS[loader][0]))
    def run(example):
        text, what = example
        seen[run_one(loader, text)] += 1

    run()
    assert seen["refused"] > 0, seen  # the damage is real: some examples must be refused
