"""VTK's and ITK's own log output, kept off the terminal and folded into ribpath's one error line.

On a bad file VTK prints a dozen coloured lines (its logger, its output window, and pyvista's
copies of them through Python's logging) and returns an empty result; ITK prints warnings the
same way. The command line installs this once: VTK's messages and pyvista's copies go to a
buffer; a reader that fails clears it before and adds its first message, the cause, to its
one error line (``with_cause``); ITK's
warning display is switched off, since every condition it warns about that matters is one of
ribpath's own checks, and ITK's errors arrive as exceptions that ribpath folds itself.
"""

from __future__ import annotations

import logging
import re
import warnings
from collections import deque
from typing import Any

_MESSAGES: deque[str] = deque(maxlen=64)  # the latest; a long run cannot grow it
_WINDOW: list[Any] = []  # the installed vtkOutputWindow, kept alive
_VTK_TEXT = re.compile(r"^\w+: In .+?, line \d+\s*\n\w+ \(0x[0-9a-fA-F]+\):\s*", re.DOTALL)


def _one_line(text: str) -> str:
    """VTK's 'ERROR: In file.cxx, line N\\nvtkClass (0x..): message' as its message alone."""
    text = _VTK_TEXT.sub("", text.strip())
    return " ".join(text.split("\n", 1)[0].split())


class _Collect(logging.Handler):
    """pyvista's copies of VTK's messages (it logs them to the root logger)."""

    def emit(self, record: logging.LogRecord) -> None:
        _MESSAGES.append(_one_line(record.getMessage()))


def install() -> None:
    """Route VTK's output and ITK's warnings away from the terminal (idempotent). It imports
    VTK and SimpleITK, so commands that read or write no data need not call it."""
    if _WINDOW:
        return
    import SimpleITK as sitk
    import vtk

    @vtk.calldata_type(vtk.VTK_STRING)
    def _on_vtk(_obj: object, _event: str, text: str) -> None:
        _MESSAGES.append(_one_line(text))

    window = vtk.vtkStringOutputWindow()
    window.AddObserver("ErrorEvent", _on_vtk)
    window.AddObserver("WarningEvent", _on_vtk)
    vtk.vtkOutputWindow.SetInstance(window)
    vtk.vtkLogger.SetStderrVerbosity(vtk.vtkLogger.VERBOSITY_OFF)
    _WINDOW.append(window)
    logging.getLogger().addHandler(_Collect(logging.WARNING))
    warnings.filterwarnings("ignore", module="pyvista")
    sitk.ProcessObject.SetGlobalWarningDisplay(False)


def clear() -> None:
    """Forget what VTK said so far (call before the read whose failure is to be explained)."""
    _MESSAGES.clear()


def with_cause(message: str) -> str:
    """``message`` and, when VTK said something since ``clear``, its first message (the
    cause; later ones are its echoes) in brackets; the buffer is cleared."""
    found = next((m for m in _MESSAGES if m), "")
    _MESSAGES.clear()
    return f"{message} (VTK: {found})" if found else message
