"""``simgen scenario list|show``: the built-in scenarios, and a scenario's every parameter with
its sampler and a few draws."""
from __future__ import annotations


MAX_SAMPLES = 1000  # scenario show --samples: draws printed per parameter


def cmd_list(args) -> int:
    from .scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        sc = load_scenario(name)
        print(f"{name:<16} {len(sc.randomizers):>2} randomizers  {sc.description}")
    return 0


def cmd_show(args) -> int:
    from ..errors import ConfigError
    from .frames import load
    from .scenario import show

    if not 1 <= args.samples <= MAX_SAMPLES:  # -1 was a numpy traceback, 10**8 ran for minutes
        raise ConfigError(None, "--samples", f"expected an integer in 1..{MAX_SAMPLES}, got {args.samples}")
    disable = [x.strip() for x in (args.disable or "").split(",") if x.strip()]
    try:
        sc = load(args.scenario, disable)
    except ConfigError as e:  # the positional SCENARIO the user typed, not generate's --scenario flag
        if e.source is None and e.field == "--scenario":
            raise ConfigError(None, "SCENARIO", e.problem) from None
        raise
    print(show(sc, samples=args.samples, seed=args.seed))
    return 0


def register(sub) -> None:
    p = sub.add_parser("scenario", help="domain-randomization scenarios: list the built-in ones, show one")
    ss = p.add_subparsers(dest="scenario_cmd", required=True, metavar="ACTION")
    q = ss.add_parser("list", help="the built-in scenarios")
    q.set_defaults(fn=cmd_list)
    q = ss.add_parser("show", help="every randomizer and parameter with its sampler and sample draws")
    q.add_argument("scenario", help="scenario YAML or built-in name")
    q.add_argument("--samples", type=int, default=3, help="draws shown per parameter (frames 0, 1, ...)")
    q.add_argument("--seed", type=int, default=0, help="capture seed the draws are made for")
    q.add_argument("--disable", default=None, help="comma-separated groups or randomizers to leave out")
    q.set_defaults(fn=cmd_show)
