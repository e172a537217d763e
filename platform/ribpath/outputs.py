"""Where a command may write: never into its own inputs, one writer per folder, no leftovers.

``claim(output, inputs)`` is held for the whole of a command that writes ``output``: it refuses
an output that is, or lies inside, one of the inputs, and takes a lock file beside the output
(``.<name>.lock``, holding the writer's pid) so a second command into the same folder refuses
while the first runs. A lock whose process is gone is taken over. Temp folders that a killed
save left beside a target are removed by the next save there (``clean_stale``).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from ribpath.errors import SceneError


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def refuse_inside(output: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str]]) -> None:
    """Refuse an ``output`` that is one of ``inputs`` or lies inside one of them."""
    out = Path(output).resolve()
    for given in inputs:
        if not given:
            continue
        src = Path(given).resolve()
        if out == src or src in out.parents:
            raise SceneError(
                f"{output}: is or lies inside the input {given}; choose another output"
            )


def lock_path(target: Path) -> Path:
    return target.parent / f".{target.name}.lock"


@contextlib.contextmanager
def claim(
    output: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str]] = ()
) -> Iterator[Path]:
    """Hold ``output`` for one writer (see the module's docstring)."""
    refuse_inside(output, inputs)
    target = Path(output).absolute()
    target.parent.mkdir(parents=True, exist_ok=True)
    lock = lock_path(target)
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            break
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and _alive(pid) and pid != os.getpid():
                raise SceneError(
                    f"{output}: another ribpath (pid {pid}) is writing it; wait for it, or remove "
                    f"{lock} if that run is gone"
                ) from None
            lock.unlink(missing_ok=True)  # left by a run that is gone
    else:
        raise SceneError(f"{output}: could not take the lock {lock}")
    with os.fdopen(fd, "w") as f:
        f.write(f"{os.getpid()}\n")
    try:
        yield target
    finally:
        lock.unlink(missing_ok=True)


def clean_stale(target: Path) -> None:
    """Remove ``.<name>.tmp-<pid>-*`` and ``.<name>.old-<pid>-*`` beside ``target`` whose
    process is gone (a save killed before it could clean up)."""
    if not target.parent.is_dir():
        return
    for kind in ("tmp", "old"):
        for p in target.parent.glob(f".{target.name}.{kind}-*"):
            pid = p.name[len(f".{target.name}.{kind}-") :].split("-")[0]
            if not pid.isdigit() or not _alive(int(pid)):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def write_json(path: str | os.PathLike[str], data: Any) -> Path:
    """``data`` as JSON at ``path``, written beside it and renamed into place (never half a
    file); NaN and infinity are refused, as every ribpath reader refuses them."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
        tmp.replace(target)
    finally:
        tmp.unlink(missing_ok=True)
    return target
