"""ribpath: map an intercostal ultrasound scanning path from a CT template onto a patient.

The public API for plugin authors lives here: ``Method``, ``Params``, ``hookimpl``, the scene
types and the shared geometry helpers.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ribpath")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"

from ribpath.errors import DataError, MethodError, ParamsError, RibpathError, SceneError
from ribpath.hookspecs import Commands, ReportSection, hookimpl
from ribpath.stages import STAGES, Method, Params, Port, Stage

__all__ = [
    "STAGES",
    "Commands",
    "DataError",
    "Method",
    "MethodError",
    "Params",
    "ParamsError",
    "Port",
    "ReportSection",
    "RibpathError",
    "SceneError",
    "Stage",
    "__version__",
    "hookimpl",
]
