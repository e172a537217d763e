"""The plugin contract: every hook a plugin may implement (documented in docs/plugin-guide.md)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from ribpath.cli import Commands
    from ribpath.render.report import ReportSection
    from ribpath.scene import Scene
    from ribpath.stages import Method

PROJECT = "ribpath"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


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
