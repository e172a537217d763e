"""A scene node: one piece of data with its kind, frame, storage and provenance."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

KINDS = ("image", "labelmap", "points", "mesh", "sweep", "transform", "path", "table", "figure")
FRAMES = ("template", "patient", "probe", "image", "none")


class Provenance(BaseModel):
    """Who made a node and how: enough to rerun it (also the manifest's schema for it)."""

    model_config = ConfigDict(extra="forbid")
    method: str = ""
    plugin: str = ""
    version: str = ""
    params: dict[str, Any] = Field(default_factory=dict)
    seconds: float = 0.0
    inputs: list[str] = Field(default_factory=list)

    @classmethod
    def of(cls, method: Any, params: BaseModel, seconds: float, inputs: list[str] | None = None):
        """Provenance of a node a ``Method`` made with ``params`` in ``seconds``."""
        return cls(
            method=method.id,
            plugin=method.plugin,
            version=method.version,
            params=params.model_dump(mode="json"),
            seconds=seconds,
            inputs=list(inputs or []),
        )

    def to_json(self) -> dict[str, Any]:
        return {**self.model_dump(mode="json"), "seconds": round(self.seconds, 6)}


@dataclass(eq=False)
class Node:
    """One node. ``data`` holds the in-memory object of the kind (see docs/formats.md).

    ``frame`` names the coordinate frame of the data; a transform names ``from``/``to`` in
    ``meta``. ``file`` and ``sha256`` are filled when the node is saved or loaded.
    """

    id: str
    kind: str
    data: Any
    frame: str = "none"
    meta: dict[str, Any] = field(default_factory=dict)
    provenance: Provenance = field(default_factory=Provenance)
    file: str = ""
    sha256: str = ""
    sidecars: dict[str, dict[str, str]] = field(default_factory=dict)
    # (scene folder, data object) this node's files were last written from or read into;
    # lets a save link unchanged files instead of encoding them again.
    _origin: tuple[str, int] | None = field(default=None, repr=False, compare=False)
