"""Off-screen report: real renders (not blank, different per scene), escaped plugin strings."""

from __future__ import annotations

import base64
import io
import re
from types import SimpleNamespace

import matplotlib.image as mpimg
import numpy as np

from ribpath import hookimpl
from ribpath.registry import Registry
from ribpath.render.report import ReportSection, build_report, write_report
from tests.conftest import make_scene


def _images(html: str) -> dict[str, np.ndarray]:
    found = re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,([^"]+)"', html)
    return {alt: mpimg.imread(io.BytesIO(base64.b64decode(b)), format="png") for alt, b in found}


def test_report_embeds_real_renders_that_differ_between_scenes(tmp_path):
    reg = Registry(only=set(), exclude=set())
    a = write_report(make_scene(0), reg, tmp_path / "a.html").read_text(encoding="utf-8")
    b = build_report(make_scene(4), reg)
    ia, ib = _images(a), _images(b)
    # template 3-D view, CT, labels, sweep, figure, and the CT extraction's slice overlay
    assert len(ia) == len(ib) == 6
    key = "3-D view: template frame"
    view_a, view_b = ia[key][..., :3], ib[key][..., :3]
    assert view_a.std() > 0.02, "3-D view is blank"
    assert (np.abs(view_a - 1).sum(axis=-1) > 0.1).mean() > 0.005, "nothing drawn on white"
    assert view_a.shape != view_b.shape or np.abs(view_a - view_b).mean() > 1e-3
    assert "Provenance" in a and "cartilage_points" in a


def test_plugin_sections_are_escaped_and_broken_ones_reported():
    @hookimpl
    def ribpath_report_sections(scene):
        return [ReportSection("<script>alert(1)</script>", "a < b", [{"k": "<b>x</b>"}])]

    @hookimpl
    def bad_sections(scene):
        raise RuntimeError("no luck")

    good = SimpleNamespace(ribpath_report_sections=ribpath_report_sections)
    reg = Registry(entry_points=False, plugins={"good": good})
    html = build_report(make_scene(), reg)
    assert "<script>" not in html and "&lt;script&gt;" in html and "&lt;b&gt;x" in html
    reg2 = Registry(
        entry_points=False,
        plugins={
            "bad": SimpleNamespace(
                ribpath_report_sections=hookimpl(specname="ribpath_report_sections")(bad_sections)
            )
        },
    )
    html2 = build_report(make_scene(), reg2)
    assert "plugin &#x27;bad&#x27; report section failed: RuntimeError: no luck" in html2


def test_a_path_with_no_safe_waypoint_renders(tmp_path):
    """Every waypoint flagged unsafe (a registration far off): the report still draws them."""
    scene = make_scene()
    for w in scene.get("template_waypoints").data.waypoints:
        w.safe = False
    html = build_report(scene, Registry(entry_points=False))
    view = _images(html)["3-D view: template frame"][..., :3]
    red = (view[..., 0] > 0.8) & (view[..., 1] < 0.3) & (view[..., 2] < 0.3)
    assert red.sum() > 20  # the unsafe waypoints are there, in red
