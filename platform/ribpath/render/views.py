"""Off-screen pictures of node data as PNG: 3-D views (PyVista), slices and frames (matplotlib).

No display is needed: VTK falls back to EGL or OSMesa when there is no X server.
"""

from __future__ import annotations

import io
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pyvista as pv
import SimpleITK as sitk

from ribpath.scene import Node, Path, Sweep, label_names

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
pv.OFF_SCREEN = True

PALETTE = [
    "#e6194b",
    "#3cb44b",
    "#4363d8",
    "#f58231",
    "#911eb4",
    "#42d4f4",
    "#f032e6",
    "#bfef45",
    "#469990",
    "#9a6324",
    "#800000",
    "#808000",
    "#000075",
    "#a9a9a9",
]


def png_bytes(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    plt.imsave(buf, rgb, format="png", metadata={"Software": None})
    return buf.getvalue()


def fig_png(fig: plt.Figure) -> bytes:
    """A matplotlib figure as PNG bytes (no timestamp metadata: same figure, same bytes)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None}, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def render_3d(nodes: list[Node], title: str = "", size: tuple[int, int] = (720, 540)) -> bytes:
    """One anterior view (patient's front, head up) of the points, meshes and paths given."""
    plotter = scene_plotter(nodes, title, size)
    rgb = plotter.screenshot(return_img=True)
    plotter.close()
    return png_bytes(rgb)


def scene_plotter(
    nodes: list[Node], title: str = "", size: tuple[int, int] = (720, 540)
) -> pv.Plotter:
    """The off-screen plotter behind ``render_3d``, ready for a screenshot (tests compare it
    with a cached image)."""
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white")
    colour = 0
    for node in nodes:
        if node.kind == "mesh":
            plotter.add_mesh(node.data, color="#d8cfc0", opacity=0.35, label=node.id)
        elif node.kind == "points":
            poly = node.data
            if "label" in poly.point_data:
                names = label_names(poly)
                for value, name in names.items():
                    part = poly.extract_points(poly.point_data["label"] == value)
                    if part.n_points:
                        plotter.add_mesh(
                            part,
                            color=PALETTE[value % len(PALETTE)],
                            point_size=4,
                            render_points_as_spheres=True,
                            label=f"{node.id}:{name}",
                        )
            else:
                plotter.add_mesh(
                    poly,
                    color=PALETTE[colour % len(PALETTE)],
                    point_size=4,
                    render_points_as_spheres=True,
                    label=node.id,
                )
                colour += 1
        elif node.kind == "path":
            _add_path(plotter, node.id, node.data)
    if title:
        plotter.add_text(title, font_size=10, color="black")
    if len(plotter.renderer.actors):
        plotter.add_legend(bcolor="white", face="circle", size=(0.28, 0.28))
    plotter.view_vector((0, -1, 0), viewup=(0, 0, 1))  # LPS: look from anterior (-y)
    plotter.reset_camera()
    return plotter


def _add_path(plotter: pv.Plotter, name: str, path: Path) -> None:
    pts = path.positions
    if len(pts) == 0:
        return
    safe = np.array([w.safe is not False for w in path.waypoints])
    cloud = pv.PolyData(pts)
    for which, colour, size, word in (
        (safe, "#00a000", 12, "safe"),
        (~safe, "#ff0000", 14, "unsafe"),
    ):
        if which.any():  # any mix, none safe included
            plotter.add_mesh(
                cloud.extract_points(which),
                color=colour,
                point_size=size,
                render_points_as_spheres=True,
                label=f"{name} ({word})",
            )
    if len(pts) > 1:
        plotter.add_mesh(pv.lines_from_points(pts), color="#006000", line_width=2)


def image_slices(img: sitk.Image, title: str, labels: bool = False) -> bytes:
    """Axial, coronal and sagittal middle slices (CT window -400..600 HU, other images their
    1-99 % range; labels coloured; a multi-component image shows its first component)."""
    if img.GetNumberOfComponentsPerPixel() > 1:
        img = sitk.VectorIndexSelectionCast(img, 0)
    img = sitk.DICOMOrient(img, "LPS") if img.GetDimension() == 3 else img
    arr = sitk.GetArrayFromImage(img).astype(float)
    lo, hi = (-400.0, 600.0) if arr.min() < -200 else tuple(np.percentile(arr, [1, 99]))
    if arr.ndim == 2:
        arr = arr[None]
    sx, sy, sz = [*img.GetSpacing(), 1.0][:3]
    z, y, x = (s // 2 for s in arr.shape)
    views = [
        ("axial", arr[z], sy / sx),
        ("coronal", arr[::-1, y, :], sz / sx),
        ("sagittal", arr[::-1, :, x], sz / sy),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    for ax, (name, sl, aspect) in zip(axes, views, strict=True):
        if labels:
            ax.imshow(sl, cmap="tab20", interpolation="nearest", aspect=aspect, vmin=0, vmax=20)
        else:
            ax.imshow(sl, cmap="gray", vmin=lo, vmax=max(hi, lo + 1), aspect=aspect)
        ax.set_title(name)
        ax.axis("off")
    fig.suptitle(title)
    return fig_png(fig)


def sweep_frames(sweep: Sweep, title: str, count: int = 8, masks: bool = False) -> bytes:
    """``count`` frames spread evenly over the sweep, with their frame numbers."""
    idx = np.unique(np.linspace(0, sweep.n_frames - 1, min(count, sweep.n_frames)).astype(int))
    fig, axes = plt.subplots(1, len(idx), figsize=(2.2 * len(idx), 2.2), squeeze=False)
    h, w = sweep.frames.shape[1:]
    extent = (0, w * sweep.spacing[0], h * sweep.spacing[1], 0)
    for ax, i in zip(axes[0], idx, strict=True):
        ax.imshow(
            sweep.frames[i],
            cmap="viridis" if masks else "gray",
            extent=extent,
            vmin=0,
            vmax=int(sweep.frames.max()) if masks else 255,
        )
        ax.set_title(f"frame {i}", fontsize=8)
        ax.axis("off")
    fig.suptitle(title)
    return fig_png(fig)
