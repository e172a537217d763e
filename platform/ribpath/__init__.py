"""ribpath: map an intercostal ultrasound scanning path from a CT template onto a patient.

The public API for plugin authors lives here: ``Method``, ``Params``, ``hookimpl``, ``STAGES``
(every stage's ports), ``Commands`` and ``ReportSection`` (what the CLI and report hooks get and
give), the errors, and the transform types a registration returns (``LinearTransform``,
``DisplacementFieldTransform``). The transform types load the scene's toolkits, so they are
imported only when first asked for.
"""

from importlib.metadata import PackageNotFoundError, version
from typing import Any

try:
    __version__ = version("ribpath")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"

from ribpath.errors import DataError, MethodError, ParamsError, RibpathError, SceneError
from ribpath.hookspecs import Commands, ReportSection, hookimpl
from ribpath.stages import STAGES, Method, Params, Port, Stage

_SCENE_TYPES = ("LinearTransform", "DisplacementFieldTransform", "Transform")


def __getattr__(name: str) -> Any:
    """The transform types, imported from ``ribpath.scene`` on first use."""
    if name in _SCENE_TYPES:
        from ribpath import scene

        return getattr(scene, name)
    raise AttributeError(f"module 'ribpath' has no attribute {name!r}")


__all__ = [
    "STAGES",
    "Commands",
    "DataError",
    "DisplacementFieldTransform",
    "LinearTransform",
    "Method",
    "MethodError",
    "Params",
    "ParamsError",
    "Port",
    "ReportSection",
    "RibpathError",
    "SceneError",
    "Stage",
    "Transform",
    "__version__",
    "hookimpl",
]
