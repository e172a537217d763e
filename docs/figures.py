"""Regenerate the pictures in docs/ from the project itself: `python docs/figures.py`."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

from ribpath.render import views
from ribpath.scene import Scene

HERE = Path(__file__).resolve().parent
PEERS = HERE.parent.parent / "shared" / "data" / "peers"


def register_face() -> None:
    """ICP of probreg's face-x onto face-y: the 3-D view `ribpath report` embeds."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "reg"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "ribpath.cli",
                "register",
                str(PEERS / "probreg-face-x.txt"),
                str(PEERS / "probreg-face-y.txt"),
                "--method",
                "registration.icp",
                "-o",
                str(out),
            ],
            check=True,
        )
        scene = Scene.load(out)
        nodes = [scene.get("fixed"), scene.get("registered_points")]
        png = views.render_3d(nodes, title="registration.icp: face-x moved onto face-y")
        (HERE / "images" / "report-3d-view.png").write_bytes(png)


def phantom() -> None:
    """The phantom: rib cage with cartilages and waypoints, CT slices, cohort variation."""
    import matplotlib.pyplot as plt
    import numpy as np
    import pyvista as pv
    import SimpleITK as sitk

    from ribpath.pipeline import run_source
    from ribpath.registry import Registry
    from ribpath_phantom import make_anatomy
    from ribpath_phantom.truth import cartilage_surface, structure_meshes, waypoints

    images = HERE / "images"
    anatomy = make_anatomy(1)
    plotter = pv.Plotter(off_screen=True, window_size=[1000, 800])
    plotter.set_background("white")
    for name, mesh in structure_meshes(anatomy, np.eye(4)).items():
        roi = name[-1] in "2345" and name.startswith("cartilage") and not name.endswith("10")
        colour = "#3b7dd8" if roi else "#9cc3f0" if name.startswith("cartilage") else "#e8dcc4"
        if name != "spine":
            plotter.add_mesh(mesh, color=colour, smooth_shading=True)
    wp = waypoints(anatomy, np.eye(4)).positions
    plotter.add_mesh(pv.PolyData(wp), color="#00a000", point_size=16, render_points_as_spheres=True)
    plotter.add_text(
        "phantom seed 1: ribs, sternum, cartilages (2-5 dark), 18 waypoints",
        font_size=11,
        color="black",
    )
    plotter.view_vector((0.25, -1, 0.15), viewup=(0, 0, 1))
    plotter.reset_camera()
    plotter.camera.zoom(1.35)
    plotter.screenshot(str(images / "phantom-cage.png"))
    plotter.close()

    scene = run_source(Registry(only={"ribpath_phantom"}), "phantom.template", {"seed": 1})
    ct = sitk.GetArrayFromImage(scene.get("ct").data)
    lab = sitk.GetArrayFromImage(scene.get("gt_labels").data)
    img = scene.get("ct").data
    origin, spacing = np.array(img.GetOrigin()), np.array(img.GetSpacing())
    cart4 = anatomy.tubes["cartilage_L4"].at(np.array([0.5]))[0][0]
    k, j, i = np.round((cart4 - origin) / spacing).astype(int)[::-1]
    cartilage = lab >= 31
    fig, axes = plt.subplots(1, 3, figsize=(18, 6.5))
    views = [
        (ct[k], cartilage[k], "axial through cartilage 4", 1.0),
        (ct[::-1, j + 3, :], cartilage[::-1, j + 3, :], "coronal through the cartilages", 1.0),
        (ct[::-1, :, i], cartilage[::-1, :, i], "sagittal through cartilage L4", 1.0),
    ]
    for ax, (sl, mask, title, aspect) in zip(axes, views, strict=True):
        ax.imshow(sl, cmap="gray", vmin=-400, vmax=600, aspect=aspect)
        ax.contour(mask, levels=[0.5], colors="#3b7dd8", linewidths=0.8)
        ax.set_title(title)
        ax.axis("off")
    fig.suptitle(
        "phantom.template seed 1, 1 mm: CT (window -400..600 HU), cartilage label outlined"
    )
    fig.tight_layout()
    fig.savefig(images / "phantom-ct.png", dpi=80)
    plt.close(fig)

    plotter = pv.Plotter(off_screen=True, window_size=[900, 700])
    plotter.set_background("white")
    for seed, colour in zip(
        range(6), ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#469990"], strict=True
    ):
        surf = cartilage_surface(make_anatomy(seed), np.eye(4))
        plotter.add_mesh(surf, color=colour, opacity=0.55, label=f"seed {seed}")
    plotter.add_legend(bcolor="white", face="circle", size=(0.18, 0.25))
    plotter.add_text(
        "cartilages 2-5 and sternum of six subjects (body frame)", font_size=11, color="black"
    )
    plotter.view_vector((0, -1, 0), viewup=(0, 0, 1))
    plotter.reset_camera()
    plotter.screenshot(str(images / "phantom-cohort.png"))
    plotter.close()


if __name__ == "__main__":
    register_face()
    phantom()
