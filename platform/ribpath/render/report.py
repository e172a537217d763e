"""The self-contained HTML report of a scene: renders, tables, provenance, plugin sections."""

from __future__ import annotations

import base64
import html
import json
import os
import uuid
from pathlib import Path as FsPath
from typing import Any

from ribpath.errors import SceneError
from ribpath.hookspecs import ReportSection
from ribpath.registry import Registry
from ribpath.render import views
from ribpath.scene import Scene

CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.85em;margin:.5em 0}
td,th{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top}
th{background:#f3f3f3}img{max-width:100%;border:1px solid #eee}
pre{background:#f7f7f7;padding:.5em;overflow-x:auto;font-size:.8em}.err{color:#b00}
"""


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return html.escape(f"{value:.4g}")
    if isinstance(value, dict | list):
        return f"<pre>{html.escape(json.dumps(value, indent=1))}</pre>"
    return html.escape(str(value))


def _table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "<p>(empty)</p>"
    cols = list(dict.fromkeys(k for r in rows for k in r))
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in cols)
    body = "".join(
        "<tr>" + "".join(f"<td>{_cell(r.get(c, ''))}</td>" for c in cols) + "</tr>" for r in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def _section(sec: ReportSection) -> str:
    parts = [f"<h2>{html.escape(sec.title)}</h2>"]
    if sec.text:
        parts.append(f"<p>{html.escape(sec.text)}</p>")
    if sec.table is not None:
        parts.append(_table(sec.table))
    parts += [_img(png, sec.title) for png in sec.figures]
    return "\n".join(parts)


def scene_sections(scene: Scene) -> list[ReportSection]:
    """The host's own sections: one 3-D view per frame, slices, sweeps, tables, figures."""
    sections = []
    for frame in scene.frames:
        shown = [n for n in scene if n.frame == frame and n.kind in ("points", "mesh", "path")]
        if shown:
            png = views.render_3d(shown, title=f"{frame} frame (anterior view, LPS mm)")
            ids = ", ".join(n.id for n in shown)
            sections.append(
                ReportSection(f"3-D view: {frame} frame", f"Nodes: {ids}.", None, [png])
            )
    for node in scene:
        if node.kind in ("image", "labelmap"):
            png = views.image_slices(node.data, node.id, labels=node.kind == "labelmap")
            sections.append(ReportSection(f"{node.kind}: {node.id}", "", None, [png]))
        elif node.kind == "sweep":
            s = node.data
            text = (
                f"{s.n_frames} frames of {s.frames.shape[2]} x {s.frames.shape[1]} px, "
                f"spacing {s.spacing[0]:.3f} x {s.spacing[1]:.3f} mm"
            )
            masks = node.id.endswith("masks")
            png = views.sweep_frames(s, node.id, masks=masks)
            sections.append(ReportSection(f"sweep: {node.id}", text, None, [png]))
        elif node.kind == "table":
            rows = [{"key": k, "value": v} for k, v in node.data.items()]
            sections.append(ReportSection(f"table: {node.id}", "", rows))
        elif node.kind == "figure":
            sections.append(ReportSection(f"figure: {node.id}", "", None, [node.data]))
    return sections


def provenance_rows(scene: Scene) -> list[dict[str, Any]]:
    return [
        {
            "node": n.id,
            "kind": n.kind,
            "frame": n.frame,
            "file": n.file,
            "method": n.provenance.method,
            "plugin": f"{n.provenance.plugin} {n.provenance.version}".strip(),
            "seconds": n.provenance.seconds,
            "inputs": ", ".join(n.provenance.inputs),
            "params": n.provenance.params,
        }
        for n in scene
    ]


def build_report(scene: Scene, registry: Registry, title: str = "ribpath report") -> str:
    """The report as one HTML string with every image embedded."""
    sections = scene_sections(scene)
    errors = []
    for impl in registry.pm.hook.ribpath_report_sections.get_hookimpls():
        try:
            extra = impl.function(scene=scene) or []
            if not all(isinstance(s, ReportSection) for s in extra):
                raise TypeError("must return a list of ReportSection")
            sections += extra
        except Exception as exc:  # a plugin's broken section must not lose the report
            errors.append(
                f"plugin '{impl.plugin_name}' report section failed: {type(exc).__name__}: {exc}"
            )
    steps = scene.meta.get("steps", [])
    body = [f"<h1>{html.escape(title)}</h1>"]
    body += [f'<p class="err">{html.escape(e)}</p>' for e in errors]
    if steps:
        rows = [
            {k: s.get(k) for k in ("step", "stage", "method", "plugin", "seconds", "metrics")}
            for s in steps
        ]
        body.append("<h2>Pipeline steps</h2>" + _table(rows))
    body += [_section(s) for s in sections]
    body.append("<h2>Provenance</h2>" + _table(provenance_rows(scene)))
    methods = [
        {
            "id": m.id,
            "stage": m.stage,
            "plugin": m.plugin,
            "version": m.version,
            "summary": m.summary,
        }
        for m in registry.methods.values()
    ]
    body.append("<h2>Installed methods</h2>" + _table(methods))
    return _page(title, body)


def _page(title: str, body: list[str]) -> str:
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'>{GENERATOR}"
        f"<title>{html.escape(title)}</title>"
        f"<style>{CSS}</style></head><body>{''.join(body)}</body></html>\n"
    )


GENERATOR = "<meta name='generator' content='ribpath'>"


def write_atomic(path: str | os.PathLike[str], text: str, replace: bool = False) -> FsPath:
    """Write ``text`` beside ``path`` and rename it into place (never half a file). An existing
    file is replaced only if it is a ribpath report, or with ``replace``; a folder never."""
    target = FsPath(path).absolute()
    if target.is_dir():
        raise SceneError(f"{path}: is a folder; give the report's file name (e.g. report.html)")
    if target.exists() and not replace and not _is_report(target):
        raise SceneError(f"{path}: exists and is not a ribpath report; pass --force to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{uuid.uuid4().hex[:8]}")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(target)
    finally:
        tmp.unlink(missing_ok=True)
    return target


def _is_report(path: FsPath) -> bool:
    try:
        with path.open("rb") as f:
            return GENERATOR.encode() in f.read(4096)
    except OSError:
        return False


def write_sections(
    sections: list[ReportSection], path: str | os.PathLike[str], title: str
) -> FsPath:
    """A report of the given sections alone (e.g. a benchmark's), written atomically."""
    body = [f"<h1>{html.escape(title)}</h1>"] + [_section(s) for s in sections]
    return write_atomic(path, _page(title, body))


def write_report(
    scene: Scene,
    registry: Registry,
    path: str | os.PathLike[str],
    title: str = "",
    replace: bool = False,
) -> FsPath:
    """Build the report and write it atomically to ``path``."""
    return write_atomic(path, build_report(scene, registry, title or "ribpath report"), replace)
