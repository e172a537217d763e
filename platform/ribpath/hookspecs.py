"""The plugin contract: every hook a plugin may implement, and the types the hooks receive and
return (``Commands``, ``ReportSection``); documented in docs/plugin-guide.md."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import pluggy

from ribpath.errors import RibpathError

if TYPE_CHECKING:
    from ribpath.scene import Scene
    from ribpath.stages import Method

PROJECT = "ribpath"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

# a command's handler: called as handler(args, registry), returns the exit code
Handler = Callable[[argparse.Namespace, Any], int]


class Commands:
    """What ``ribpath_cli`` receives: a way to add (sub-)commands."""

    def __init__(self, sub: argparse._SubParsersAction, groups: dict[str, Any]) -> None:
        self._sub, self._groups = sub, groups

    def add(
        self, name: str, help: str, handler: Handler, parent: str | None = None
    ) -> argparse.ArgumentParser:
        sub = self._groups[parent] if parent else self._sub
        if name in sub.choices:
            raise RibpathError(f"command '{' '.join(filter(None, [parent, name]))}' exists twice")
        parser = sub.add_parser(name, help=help, description=help)
        parser.set_defaults(handler=handler)
        return parser


@dataclass
class ReportSection:
    """A section a plugin adds to the report; every string is escaped by the host."""

    title: str
    text: str = ""
    table: list[dict[str, Any]] | None = None
    figures: list[bytes] = field(default_factory=list)


@hookspec
def ribpath_methods() -> list[Method]:
    """Return the methods (stage implementations) this plugin contributes.

    Each ``Method`` has an exact ``id`` (``registration.cpd``), the ``stage`` it implements, a
    pydantic ``params`` model and a ``run(inputs, params)`` callable. Ids are unique across all
    installed plugins; a clash is an error naming both plugins.
    """


@hookspec
def ribpath_cli(commands: Commands) -> None:
    """Add sub-commands to the ``ribpath`` command line.

    Call ``commands.add(name, help, handler, parent=None)``; it returns the ``argparse`` parser to
    add arguments to. ``parent`` puts the command under a group (``phantom``, ``train``).
    """


@hookspec
def ribpath_report_sections(scene: Scene) -> list[ReportSection]:
    """Return extra report sections for a scene (an empty list when nothing applies).

    A section holds a title, text, an optional table and PNG figures; the host escapes every
    string, so plugins never write raw HTML.
    """
