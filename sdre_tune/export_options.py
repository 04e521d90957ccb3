"""The export options every command that writes tuned gains takes (``--format``, ``--node``).

Light on purpose (click only): the service CLI's commands import it without the tuner. The
formats and the default node are ``tuner.export``'s; ``tests/cli`` checks they agree.
"""

from __future__ import annotations

from typing import Any

import click

#: ``tuner.export.FORMATS``'s names, and its DEFAULT_NODE.
FORMAT_NAMES = ("yaml", "ros2", "json")
DEFAULT_NODE = "sdre_controller"


def _check_node(ctx: click.Context, param: click.Parameter, value: str) -> str:
    from tuner.export import ExportError, check_format

    try:
        check_format("yaml", value)
    except ExportError as exc:
        raise click.BadParameter(str(exc)) from None
    return value


def export_format_options(f: Any) -> Any:
    """``--format yaml|ros2|json`` and ``--node NAME`` (the ROS 2 node of a ros2 file)."""
    f = click.option(
        "--node",
        default=DEFAULT_NODE,
        show_default=True,
        metavar="NAME",
        callback=_check_node,
        help="The ROS 2 node a ros2 file configures (<node>: ros__parameters:).",
    )(f)
    return click.option(
        "--format",
        "fmt",
        type=click.Choice(FORMAT_NAMES),
        default="yaml",
        show_default=True,
        help="yaml: the gains file simulate --gains reads; ros2: a ROS 2 parameters file; "
        "json: the yaml file's content as JSON.",
    )(f)
