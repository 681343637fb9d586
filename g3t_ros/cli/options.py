"""Command-line flags built from parameter declarations (``g3t_ros.settings``).

Each setting ``name`` becomes ``--name-with-dashes`` (``rgbd.ransac_iters``: ``--rgbd.ransac-iters``;
booleans also ``--no-...``; lists take their numbers).  Flags default to "not given", so that a
command can layer its values: the declared defaults, then the command's own defaults, then
``--params-file``, then the flags.
"""
from __future__ import annotations

import argparse
import json
from typing import Any

from g3t_ros.settings import Setting, choices_of

METAVARS = {int: "N", float: "X", str: "TEXT"}


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_setting_flags(parser: argparse.ArgumentParser, specs: tuple[Setting, ...], title: str) -> None:
    group = parser.add_argument_group(title)
    for s in specs:
        kwargs: dict[str, Any] = {"dest": s.name, "default": argparse.SUPPRESS,
                                  "help": f"{s.doc} (default: {json.dumps(s.default)})".replace("%", "%%")}
        if isinstance(s.default, bool):
            kwargs["action"] = argparse.BooleanOptionalAction
        elif isinstance(s.default, list):
            item = type(s.default[0]) if s.default else s.items  # an empty list (of names) takes any number
            kwargs.update(type=item, nargs=len(s.default) or "*", metavar=METAVARS[item])
        elif choices_of(s):
            kwargs.update(type=type(s.default), choices=choices_of(s))
        else:
            kwargs.update(type=type(s.default), metavar=METAVARS[type(s.default)])
        group.add_argument(flag(s.name), **kwargs)


def given(args: argparse.Namespace, specs: tuple[Setting, ...]) -> dict[str, Any]:
    """{name: value} of the flags of ``specs`` given on the command line."""
    return {s.name: getattr(args, s.name) for s in specs if hasattr(args, s.name)}


def add_params_file(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params-file", metavar="YAML",
                        help="ROS 2 parameter file of the nodes, e.g. config/g3t.yaml (flags given here win)")
