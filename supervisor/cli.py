"""``ess supervisor``: the supervisor process on a CAN bus (see :mod:`supervisor.process`)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from supervisor import process

    p = sub.add_parser(
        "supervisor",
        help="run the supervisor on a CAN bus (lockstep or real time) until SIGINT/SIGTERM",
        description=(process.__doc__ or "").split("\n\n")[0],
    )
    process.add_arguments(p)
    p.set_defaults(func=process.main)
