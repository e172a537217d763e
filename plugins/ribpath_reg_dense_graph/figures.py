"""Off-screen render of the two graphs over their clouds, corresponding nodes joined."""

from __future__ import annotations

import numpy as np
import pyvista as pv

from ribpath.geometry import pca_frame
from ribpath.render.views import png_bytes


def _lines(nodes: np.ndarray, edges: np.ndarray) -> pv.PolyData:
    cells = np.hstack([np.full((len(edges), 1), 2), edges]).ravel()
    return pv.PolyData(np.asarray(nodes, float), lines=cells)


def graphs_png(
    template: np.ndarray,
    patient: np.ndarray,
    g_ct: np.ndarray,
    g_us: np.ndarray,
    edges: np.ndarray,
    unsupported: list[int],
    size: tuple[int, int] = (900, 650),
) -> bytes:
    """Template cloud and G_ct (red, as aligned), patient cloud and G_us (blue), grey links
    between corresponding nodes, unsupported nodes black; viewed along the clouds' thinnest
    axis (antero-posterior)."""
    p = pv.Plotter(off_screen=True, window_size=list(size))
    p.set_background("white")
    p.add_mesh(pv.PolyData(template), color="#f2b8b0", point_size=2, label="template (aligned)")
    p.add_mesh(pv.PolyData(patient), color="#b0c8f2", point_size=2, label="patient cloud")
    p.add_mesh(_lines(g_ct, edges), color="#c0392b", line_width=2, label="G_ct")
    p.add_mesh(_lines(g_us, edges), color="#1f4fa0", line_width=2, label="G_us")
    links = np.stack([np.arange(len(g_us)), np.arange(len(g_us)) + len(g_us)], 1)
    p.add_mesh(_lines(np.concatenate([g_ct, g_us]), links), color="#888888", line_width=1)
    if unsupported:
        p.add_mesh(
            pv.PolyData(g_us[unsupported]),
            color="black",
            point_size=9,
            render_points_as_spheres=True,
            label="unsupported nodes",
        )
    p.add_legend(bcolor="white", face="circle", size=(0.25, 0.22))
    _, axes, _ = pca_frame(np.concatenate([template, patient]))
    p.view_vector(axes[2], viewup=axes[1])
    p.reset_camera()
    rgb = p.screenshot(return_img=True)
    p.close()
    return png_bytes(rgb)
