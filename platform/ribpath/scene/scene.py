"""The scene: a folder with a ``scene.json`` manifest and one storage file per node.

Saving is atomic (the whole folder is written beside the target, then renamed into place), so a
crash never leaves a half-written scene; it never replaces another scene unasked, and keeps the
files a user put in the folder. Loading checks the manifest, that every file stays inside
the folder, and every file's sha256, and names the offending file when something is wrong.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path as FsPath
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ribpath.errors import DataError, SceneError
from ribpath.outputs import clean_stale
from ribpath.scene import storage
from ribpath.scene.data import attach_label_names
from ribpath.scene.node import FRAMES, KINDS, Node, Provenance

FORMAT_NAME = "ribpath-scene"
FORMAT_VERSION = 2  # 2: transform files in ITK's resampling direction
MANIFEST = "scene.json"
NODE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def _listed(manifest: FsPath) -> set[str] | None:
    """Files a scene manifest lists (None when it cannot be read: then nothing counts as
    listed, so everything is kept)."""
    try:
        raw = json.loads(manifest.read_text(encoding="utf-8"))
        files = {MANIFEST}
        for n in raw["nodes"]:
            files.add(n["file"])
            files.update(s["file"] for s in (n.get("sidecars") or {}).values())
        return files
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _keep_unlisted(old: FsPath, new: FsPath) -> None:
    """Carry the files of ``old`` that its manifest does not list into ``new`` (hard links,
    else copies), so replacing a scene keeps what a user put beside it."""
    listed = _listed(old / MANIFEST) or {MANIFEST}
    for path in sorted(old.rglob("*")):
        rel = path.relative_to(old)
        if path.is_dir() or str(rel) in listed or (new / rel).exists():
            continue
        (new / rel).parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(path, new / rel)
        except OSError:
            shutil.copy2(path, new / rel)


class _FileRef(BaseModel):
    model_config = ConfigDict(extra="forbid")
    file: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class _ManifestNode(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: str = Field(pattern=NODE_ID.pattern)
    kind: str
    frame: str = "none"
    file: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    sidecars: dict[str, _FileRef] = Field(default_factory=dict)
    meta: dict[str, Any] = Field(default_factory=dict)
    provenance: Provenance = Field(default_factory=Provenance)


class _Manifest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    format: str
    version: int
    coordinate_system: str = "LPS"
    units: str = "mm"
    frames: list[str] = Field(default_factory=list)
    meta: dict[str, Any] = Field(default_factory=dict)
    nodes: list[_ManifestNode]


def sha256_file(path: FsPath) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _inside(folder: FsPath, rel: str, manifest: FsPath) -> FsPath:
    """Resolve ``rel`` inside ``folder`` or refuse, naming the manifest and the path."""
    p = FsPath(rel)
    if p.is_absolute() or ".." in p.parts or not rel:
        raise SceneError(f"{manifest}: file path {rel!r} leaves the scene folder")
    full = (folder / p).resolve()
    if not full.is_relative_to(folder.resolve()):
        raise SceneError(f"{manifest}: file path {rel!r} leaves the scene folder")
    return full


def _no_constant(name: str) -> Any:
    """JSON's NaN and Infinity are no numbers a scene may hold."""
    raise ValueError(f"{name} is not a number a scene may hold")


class Scene:
    """An ordered set of nodes, keyed by id, with free scene-level ``meta``."""

    def __init__(self, nodes: list[Node] | None = None, meta: dict[str, Any] | None = None):
        self._nodes: dict[str, Node] = {}
        self.meta: dict[str, Any] = dict(meta or {})
        self._own: set[FsPath] = set()  # folders this scene came from or was saved to
        for node in nodes or []:
            self.add(node)

    # ------------------------------------------------------------ container
    def add(self, node: Node) -> Node:
        """Validate ``node`` and add it, replacing a node with the same id."""
        if not NODE_ID.fullmatch(node.id):
            raise DataError(f"node id {node.id!r} must be letters, digits, '_', '.', '-'")
        if node.kind not in KINDS:
            raise DataError(f"node '{node.id}': unknown kind '{node.kind}'")
        if node.frame not in FRAMES:
            raise DataError(f"node '{node.id}': unknown frame '{node.frame}' (known: {FRAMES})")
        try:
            storage.validate(node.kind, node.data, node.meta)
        except DataError as exc:
            raise DataError(f"node '{node.id}' ({node.kind}): {exc}") from None
        self._nodes[node.id] = node
        return node

    def get(self, node_id: str) -> Node:
        try:
            return self._nodes[node_id]
        except KeyError:
            raise SceneError(f"scene has no node '{node_id}'") from None

    def __contains__(self, node_id: object) -> bool:
        return node_id in self._nodes

    def __iter__(self) -> Iterator[Node]:
        return iter(list(self._nodes.values()))

    def __len__(self) -> int:
        return len(self._nodes)

    @property
    def ids(self) -> list[str]:
        return list(self._nodes)

    def steps(self, stage: str | None = None, method: str | None = None) -> list[dict[str, Any]]:
        """The records of the steps that made this scene (``meta.steps``: step, stage, method,
        plugin, seconds, metrics, diagnostics), oldest first; only those of ``stage`` and/or
        ``method`` when given. What report hooks read instead of parsing the meta."""
        return [
            dict(s)
            for s in self.meta.get("steps", [])
            if (stage is None or s.get("stage") == stage)
            and (method is None or s.get("method") == method)
        ]

    @property
    def frames(self) -> list[str]:
        return sorted({n.frame for n in self._nodes.values()} - {"none"})

    # ------------------------------------------------------------ saving
    def save(self, folder: str | os.PathLike[str], replace: bool = False) -> FsPath:
        """Write the scene to ``folder`` atomically (written beside it, then swapped in).

        A folder that holds another scene is replaced only with ``replace`` (the CLI's
        ``--force``), or when this scene was loaded from it or saved there before; a folder that
        is neither empty nor a scene is never touched. Files the old manifest does not list (a
        user's notes) are kept. Node files are copies: editing one never changes an input.
        """
        target = FsPath(folder).absolute()
        if target.exists():
            if (target / MANIFEST).is_file():
                if not (replace or target in self._own):
                    raise SceneError(
                        f"{target}: holds a scene this command did not write; "
                        "pass --force to replace it (files it does not list are kept)"
                    )
            elif not target.is_dir() or any(target.iterdir()):
                raise SceneError(f"{target}: exists and is not a scene folder; not overwriting it")
        for node in self._nodes.values():  # data may have been changed in place since add()
            try:
                storage.validate(node.kind, node.data, node.meta)
            except DataError as exc:
                raise DataError(f"node '{node.id}' ({node.kind}): {exc}") from None
        target.parent.mkdir(parents=True, exist_ok=True)
        clean_stale(target)
        tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        tmp = target.parent / f".{target.name}.tmp-{tag}"
        tmp.mkdir()
        old = None
        try:
            entries = [self._write_node(node, tmp, target) for node in self._nodes.values()]
            manifest = {
                "format": FORMAT_NAME,
                "version": FORMAT_VERSION,
                "coordinate_system": "LPS",
                "units": "mm",
                "frames": self.frames,
                "meta": self.meta,
                "nodes": entries,
            }
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1, allow_nan=False) + "\n")
            if target.exists():
                _keep_unlisted(target, tmp)
                old = target.parent / f".{target.name}.old-{tag}"
                target.rename(old)
            tmp.rename(target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            if old is not None and not target.exists():
                old.rename(target)  # the swap failed half-way: put the old scene back
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        for node in self._nodes.values():
            node._origin = (str(target), node.data)
        self._own.add(target)
        return target

    def _write_node(self, node: Node, tmp: FsPath, target: FsPath) -> dict[str, Any]:
        name = storage.file_name(node.id, node.kind, node.data)
        reused = self._reuse_unchanged(node, name, tmp, target)
        if not reused:
            if node.kind == "labelmap":  # the colour table beside it names every value
                attach_label_names(node.data, node.meta.get("labels", {}))
            sidecars = storage.FORMATS[node.kind].write(node.data, tmp / name)
            node.sidecars = {
                role: {"file": p.name, "sha256": sha256_file(p)} for role, p in sidecars.items()
            }
            node.sha256 = sha256_file(tmp / name)
        node.file = name
        entry = {
            "id": node.id,
            "kind": node.kind,
            "frame": node.frame,
            "file": name,
            "sha256": node.sha256,
            "sidecars": node.sidecars,
            "meta": node.meta,
            "provenance": node.provenance.to_json(),
        }
        return entry

    @staticmethod
    def _reuse_unchanged(node: Node, name: str, tmp: FsPath, target: FsPath) -> bool:
        """Reuse the files of a node whose data is the object it was loaded from: hard links
        within the scene's own folder (a later save of the same scene), copies from any other
        (so an output never shares storage with an input)."""
        if node._origin is None or node._origin[1] is not node.data or not node.file:
            return False
        src = FsPath(node._origin[0])
        files = [(node.file, name)] + [(s["file"], s["file"]) for s in node.sidecars.values()]
        if not all((src / f).is_file() for f, _ in files) or node.file != name:
            return False
        for f, dst in files:
            if src == target:
                try:
                    os.link(src / f, tmp / dst)
                    continue
                except OSError:
                    pass
            shutil.copy2(src / f, tmp / dst)
        return True

    # ------------------------------------------------------------ loading
    @classmethod
    def load(cls, folder: str | os.PathLike[str]) -> Scene:
        """Read a scene folder, checking the manifest, paths, hashes and every file's contents."""
        root = FsPath(folder).absolute()
        manifest_path = root / MANIFEST
        if not manifest_path.is_file():
            raise SceneError(f"{root}: not a scene folder (no {MANIFEST})")
        try:
            raw = json.loads(manifest_path.read_text(encoding="utf-8"), parse_constant=_no_constant)
        except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as exc:
            raise SceneError(f"{manifest_path}: malformed JSON ({exc})") from None
        if isinstance(raw, dict) and raw.get("format") != FORMAT_NAME:
            raise SceneError(f"{manifest_path}: not a ribpath scene (format {raw.get('format')!r})")
        if isinstance(raw, dict) and raw.get("version") != FORMAT_VERSION:
            raise SceneError(
                f"{manifest_path}: unknown scene format version {raw.get('version')!r} "
                f"(this ribpath reads version {FORMAT_VERSION})"
            )
        try:
            manifest = _Manifest.model_validate(raw)
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            raise SceneError(
                f"{manifest_path}: invalid manifest at {where}: {err['msg']}"
            ) from None
        if manifest.coordinate_system != "LPS" or manifest.units != "mm":
            raise SceneError(f"{manifest_path}: only LPS millimetre scenes are supported")
        scene = cls(meta=manifest.meta)
        scene._own.add(root)
        seen: set[str] = set()
        for entry in manifest.nodes:
            if entry.id in seen:
                raise SceneError(f"{manifest_path}: node id '{entry.id}' appears twice")
            seen.add(entry.id)
            if entry.kind not in KINDS:
                raise SceneError(
                    f"{manifest_path}: node '{entry.id}' has unknown kind {entry.kind!r}"
                )
            scene.add(cls._read_node(root, manifest_path, entry))
        return scene

    @staticmethod
    def _read_node(root: FsPath, manifest_path: FsPath, entry: _ManifestNode) -> Node:
        refs = {"": _FileRef(file=entry.file, sha256=entry.sha256), **entry.sidecars}
        paths: dict[str, FsPath] = {}
        for role, ref in refs.items():
            full = _inside(root, ref.file, manifest_path)
            if not full.is_file():
                raise SceneError(f"{full}: file listed in {MANIFEST} is missing")
            if sha256_file(full) != ref.sha256:
                raise SceneError(
                    f"{full}: sha256 does not match {MANIFEST} (file changed or corrupt)"
                )
            paths[role] = full
        main = paths.pop("")
        try:
            data = storage.FORMATS[entry.kind].read(main, paths)
            storage.validate(entry.kind, data, entry.meta)
        except Exception as exc:  # readers raise many types; one line naming the file
            lines = str(exc).strip().splitlines()
            msg = (lines[-1] if lines else type(exc).__name__).removeprefix(f"{main.name}: ")
            raise SceneError(f"{main}: cannot read as {entry.kind}: {msg}") from None
        node = Node(
            id=entry.id,
            kind=entry.kind,
            data=data,
            frame=entry.frame,
            meta=entry.meta,
            provenance=entry.provenance,
            file=entry.file,
            sha256=entry.sha256,
            sidecars={r: s.model_dump() for r, s in entry.sidecars.items()},
        )
        node._origin = (str(root), data)
        return node
