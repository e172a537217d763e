"""Error types the host raises; each carries one line a user can act on."""

from __future__ import annotations


class RibpathError(Exception):
    """Base class: the CLI prints ``str(error)`` as one line and exits non-zero."""


class SceneError(RibpathError):
    """A scene folder, manifest or storage file is missing, malformed or inconsistent."""


class DataError(RibpathError):
    """In-memory data does not satisfy its node kind's rules (NaN, wrong shape, ...)."""


class PluginError(RibpathError):
    """A plugin could not be loaded or validated (missing fields, duplicate ids)."""


class ParamsError(RibpathError):
    """A method parameter is unknown or out of bounds."""


class MethodError(RibpathError):
    """A method failed while running; names the plugin, method, step and the cause."""

    def __init__(self, *, plugin: str, method: str, step: str, cause: str) -> None:
        self.plugin, self.method, self.step, self.cause = plugin, method, step, cause
        super().__init__(f"step '{step}': method '{method}' (plugin '{plugin}') failed: {cause}")


class PipelineError(RibpathError):
    """A pipeline file or a step's wiring (missing method, missing input) is wrong."""
