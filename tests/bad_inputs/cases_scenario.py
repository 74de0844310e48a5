"""Bad-input rows (issue 15) for domain-randomization scenarios: unknown randomizers and
parameters, impossible samplers, names that do not exist, a placement that cannot fit."""
from __future__ import annotations

from bad_inputs._case import BadCase
from bad_inputs.cases_config import TINY, files

RULES = "region: {x: [-15, 15], y: [-15, 15]}\nheight_min: 1\nheight_max: 2\nmin_distinct_layers: 1\nmax_sky_fraction: 1.0\n"
RIG = "name: c\nsensors:\n  - {name: cam, spec: {name: t, width: 16, height: 12, fovy_deg: 60}}\n"


def show(key: str, text: str, fragment: str) -> BadCase:
    return BadCase(f"scenario-{key}", "config", ("scenario", "show", "{tmp}/sc.yaml"), fragment, files(sc_yaml=text))


def gen(key: str, text: str, fragment: str, *extra: str) -> BadCase:
    return BadCase(f"scenario-gen-{key}", "config",
                   ("generate", "--scenario", "{tmp}/sc.yaml", "--scene", "{tmp}/s.yaml", "--rig", "{tmp}/r.yaml",
                    "--rules", "{tmp}/rules.yaml", "--frames", "1", "--out", "{tmp}/o", "--quiet", *extra), fragment,
                   files(sc_yaml=text, s_yaml=TINY, r_yaml=RIG, rules_yaml=RULES), slow=True)


CASES = [
    show("unknown-randomizer", "randomizers: {a: {type: confetti}}\n", "unknown randomizer 'confetti'"),
    show("unknown-parameter", "randomizers: {fog: {params: {thickness: 1}}}\n", "randomizers.fog.params.thickness"),
    show("min-gt-max", "randomizers: {fog: {params: {density: {uniform: [0.5, 0.1]}}}}\n", "min <= max"),
    show("negative-std", "randomizers: {camera_pose: {params: {roll_deg: {truncated_normal: [0, -1, -2, 2]}}}}\n",
         "std >= 0"),
    show("zero-weights", "randomizers: {fog: {params: {density: {categorical: [0.0, 0.1], weights: [0, 0]}}}}\n",
         "positive sum"),
    show("unbounded-normal", "randomizers: {fog: {params: {density: {normal: [0.01, 0.01]}}}}\n", "truncated_normal"),
    show("scene-hook-per-frame", "randomizers: {scatter: {scope: frame}}\n", "scope"),
    show("unknown-field", "randomisers: {}\n", "unknown scenario field"),
    # session 9: the positional SCENARIO was named --scenario, the user's --disable the file's own disable field,
    # and an unknown name under extends: --scenario
    BadCase("scenario-unknown-name", "config", ("scenario", "show", "no-such-scenario"),
            "simgen: error: SCENARIO: expected a scenario file or a built-in scenario"),
    BadCase("scenario-disable-unknown-group", "config", ("scenario", "show", "dr-town", "--disable", "weather"),
            "simgen: error: --disable: expected a group"),
    BadCase("scenario-gen-disable-unknown-group", "config",
            ("generate", "--scenario", "dr-town", "--disable", "weather", "--frames", "1", "--out", "{tmp}/o",
             "--quiet"),
            "simgen: error: --disable: expected a group"),
    show("extends-unknown-name", "extends: no-such-scenario\n",
         "sc.yaml: extends: expected a scenario file or a built-in scenario"),
    gen("unknown-prefab", "randomizers: {scatter: {params: {prefab: unicorn}}}\n", "unknown prefab or category 'unicorn'"),
    gen("unknown-texture", "randomizers: {texture: {params: {texture: {categorical: [lava]}}}}\n",
        "unknown texture 'lava'"),
    gen("placement-cannot-fit", "randomizers: {scatter: {params: {prefab: g, count: 400, min_spacing_m: 4, "
        "max_attempts: 500}}}\n", "placed only"),
    # session 8: a TypeError (a list as the type, found by fuzzing scenario files), a numpy traceback, minutes
    show("type-list", "randomizers: {a: {type: [fog]}}\n",
         "sc.yaml: randomizers.a.type: unknown randomizer ['fog'] (randomizers: "),
    BadCase("scenario-show-samples-negative", "config", ("scenario", "show", "dr-town", "--samples", "-1"),
            "--samples: expected an integer in 1..1000, got -1"),
    BadCase("scenario-show-samples-huge", "config", ("scenario", "show", "dr-town", "--samples", "100000000"),
            "--samples: expected an integer in 1..1000, got 100000000"),
]
