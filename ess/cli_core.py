"""``ess config check``: validate configuration files without starting anything."""

from __future__ import annotations

import argparse
import importlib

from ess import paths
from ess.config import load

# (config file stem, module, dataclass, top-level table or None)
KNOWN_CONFIGS: tuple[tuple[str, str, str, str | None], ...] = (
    ("bus", "ess.messages", "BusConfig", None),
    ("plant", "plant_sim.params", "PlantParams", None),
    ("controllers", "supervisor.params", "ControllerParams", None),
    ("ess", "supervisor.ess_params", "EssParams", None),
    ("node", "supervisor.node", "NodeParams", None),
)


def _check(args: argparse.Namespace) -> int:
    checked = []
    for stem, modname, clsname, table in KNOWN_CONFIGS:
        if args.only and stem not in args.only:
            continue
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError:
            continue
        path = paths.config_file(stem)
        if not path.exists():
            continue
        files = [path, *(args.override or [])] if args.only == [stem] else [path]
        load(getattr(mod, clsname), *files, table=table)
        checked.append(str(path))
    print("ok: " + ", ".join(checked))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="configuration utilities")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION")
    csub.required = True
    c = csub.add_parser("check", help="load and range-check the configuration files")
    c.add_argument("--only", nargs="*", help="check only these config stems (bus, plant, controllers, ess, node)")
    c.add_argument("--override", nargs="*", help="with a single --only: files merged over it (e.g. a true-machine file)")
    c.set_defaults(func=_check)
