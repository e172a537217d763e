"""Regenerate the pictures in docs/ from the project itself: `python docs/figures.py`."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ribpath.render import views
from ribpath.scene import Scene

HERE = Path(__file__).resolve().parent
PEERS = HERE.parent.parent / "shared" / "data" / "peers"
REAL_CT = HERE.parent.parent / "shared" / "data" / "real" / "ct"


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


def demo() -> None:
    """`ribpath demo`'s P_us and transferred path (safe / unsafe), brought back into the
    template's frame by the coarse alignment's inverse so the view is anterior."""
    import dataclasses
    import json

    from ribpath.scene import DisplacementFieldTransform, LinearTransform, Node
    from ribpath.scene import Path as WaypointPath

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        subprocess.run([sys.executable, "-m", "ribpath.cli", "demo", "-o", str(out)], check=True)
        scene = Scene.load(out / "scene")
        error = json.loads((out / "scene" / "evaluation.json").read_text())["path_error_mm"]
    align = scene.get("alignment").data  # linear, or a field where each arch was fitted apart
    back = (
        align.inverse()
        if isinstance(align, LinearTransform)
        else DisplacementFieldTransform(align.resampling_field())
    )
    cloud = scene.get("us_points").data.copy()
    cloud.points = back.apply(np.asarray(cloud.points))
    path = WaypointPath(
        [
            dataclasses.replace(w, position=back.apply(w.position[None])[0])
            for w in scene.get("patient_waypoints").data.waypoints
        ]
    )
    nodes = [Node("P_us", "points", cloud, "template"), Node("path", "path", path, "template")]
    title = f"ribpath demo: P_us and the transferred path (mean error {error['mean']:.2f} mm)"
    (HERE / "images" / "demo-path.png").write_bytes(views.render_3d(nodes, title=title))


def phantom() -> None:
    """The phantom: rib cage with cartilages and waypoints, CT slices, cohort variation."""
    import matplotlib.pyplot as plt
    import numpy as np
    import pyvista as pv
    import SimpleITK as sitk

    from ribpath.pipeline import run_source
    from ribpath.registry import Registry
    from ribpath_phantom.method import make_anatomy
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


def simulator() -> None:
    """Simulated frames of each class next to their masks, and the sweep over the rib cage."""
    import matplotlib.pyplot as plt
    import numpy as np
    import pyvista as pv

    from ribpath.pipeline import run_source
    from ribpath.registry import Registry
    from ribpath_phantom.bmode import CLASSES
    from ribpath_phantom.method import make_anatomy
    from ribpath_phantom.truth import structure_meshes

    images = HERE / "images"
    seed = 2
    scene = run_source(
        Registry(only={"ribpath_phantom"}), "phantom.patient", {"seed": seed, "frames": 600}
    )
    sweep, masks = scene.get("sweep").data, scene.get("gt_sweep_masks").data
    table = scene.get("gt_sweep_classes").data
    classes = np.array([CLASSES.index(c) for c in table["frame_class"]])
    sx, sy = sweep.spacing
    extent = (0, sweep.frames.shape[2] * sx, sweep.frames.shape[1] * sy, 0)
    picks = {name: np.flatnonzero(classes == i) for i, name in enumerate(CLASSES)}
    fig, axes = plt.subplots(3, 5, figsize=(20, 10.5))
    for col, name in enumerate(CLASSES):
        idx = picks[name]
        for row, frac in enumerate((0.3, 0.7)):
            ax = axes[row, col]
            if not len(idx):
                ax.axis("off")
                continue
            i = idx[int(frac * (len(idx) - 1))]
            ax.imshow(sweep.frames[i], cmap="gray", vmin=0, vmax=255, extent=extent)
            ax.set_title(f"{name} (frame {i})")
            ax.set_xlabel("mm")
            if row == 1:
                m = np.ma.masked_equal(masks.frames[i], 0)
                axes[2, col].imshow(sweep.frames[i], cmap="gray", vmin=0, vmax=255, extent=extent)
                axes[2, col].imshow(m, cmap="autumn", alpha=0.55, vmin=1, vmax=3, extent=extent)
                axes[2, col].set_title(f"frame {i}: mask (cartilage, rib, sternum)")
    fig.suptitle(
        f"phantom.patient seed {seed}: simulated 7.5 MHz linear-probe frames, 38.4 x 35 mm, "
        f"by class; bottom: ground-truth masks; counts {table['counts']}"
    )
    fig.tight_layout()
    fig.savefig(images / "simulator-classes.png", dpi=70)
    plt.close(fig)

    pose = np.array(scene.get("gt_anatomy").data["pose"])
    plotter = pv.Plotter(off_screen=True, window_size=[1000, 800])
    plotter.set_background("white")
    for name, mesh in structure_meshes(make_anatomy(seed), pose).items():
        if name != "spine":
            colour = "#3b7dd8" if name.startswith("cartilage") else "#e8dcc4"
            plotter.add_mesh(mesh, color=colour, smooth_shading=True)
    w, h = sweep.frames.shape[2] * sx, sweep.frames.shape[1] * sy
    corners = np.array([[0, 0, 0, 1], [w, 0, 0, 1], [w, h, 0, 1], [0, h, 0, 1]], float)
    for i in range(0, sweep.n_frames, 12):
        quad = (corners @ sweep.image_to_reference[i].T)[:, :3]
        plane = pv.PolyData(quad, faces=[4, 0, 1, 2, 3])
        plotter.add_mesh(plane, color="#00a000", opacity=0.15)
    plotter.add_text(
        "robot sweep: every 12th image plane over the patient's cartilages",
        font_size=11,
        color="black",
    )
    up = pose[:3, :3] @ np.array([0, -1.0, 0])
    head = pose[:3, :3] @ np.array([0, 0, 1.0])
    plotter.view_vector(up + 0.3 * head, viewup=head)
    plotter.reset_camera()
    plotter.camera.zoom(1.5)
    plotter.screenshot(str(images / "simulator-sweep.png"))
    plotter.close()


def _unseen_patient(frames: int = 600):
    from ribpath.pipeline import run_source
    from ribpath.registry import Registry

    reg = Registry(only={"ribpath_phantom"})
    return run_source(reg, "phantom.patient", {"seed": 2001, "frames": frames})


def usseg() -> None:
    """CUS-Net's masks on an unseen sweep, and the VAE repairing decayed masks."""
    import numpy as np

    from ribpath_usseg import CusNetParams
    from ribpath_usseg.cusnet import CusNet
    from ribpath_usseg.data import CARTILAGE, class_indices
    from ribpath_usseg.evaluate import vae_on_decayed
    from ribpath_usseg.figures import overlay_frames, vae_examples
    from ribpath_usseg.method import run_cusnet

    scene = _unseen_patient()
    inputs = {
        "sweep": scene.get("sweep").data,
        "gt_masks": scene.get("gt_sweep_masks").data,
        "gt_classes": scene.get("gt_sweep_classes").data,
    }
    out = run_cusnet(inputs, CusNetParams())
    png = overlay_frames(inputs["sweep"], out["masks"], out["classes"])
    (HERE / "images" / "usseg-frames.png").write_bytes(png)
    cls = class_indices(inputs["gt_classes"], "figures")
    masks = inputs["gt_masks"].frames[cls == CARTILAGE] == 1
    masks = masks[masks.sum((1, 2)) > 3000]
    picks = masks[np.linspace(0, len(masks) - 1, 6).astype(int)]
    result = vae_on_decayed(CusNet(), picks, seed=1)
    (HERE / "images" / "usseg-vae.png").write_bytes(vae_examples(*result["examples"][:3]))


def usseg_plus() -> None:
    """CUS-Net on the shared real PLUS recording (a spine phantom), as `ribpath segment` reads
    it with its configuration."""
    from types import SimpleNamespace

    from ribpath.vocabulary import FRAME_CLASSES
    from ribpath_usseg.cusnet import CusNet
    from ribpath_usseg.figures import overlay_frames
    from ribpath_usseg.single import read_image

    us = REAL_CT.parent / "us"
    image = read_image(
        us / "SpinePhantomFreehand.igs.mha",
        None,
        us / "PlusDeviceSet_SpinePhantomFreehandReconstructionOnly.xml",
    )
    seg = CusNet().segment(image.frames, spacing=image.spacing)
    frames = SimpleNamespace(frames=image.frames, spacing=image.spacing, n_frames=len(seg.masks))
    names = {"frame_class": [FRAME_CLASSES[int(c)] for c in seg.classes]}
    png = overlay_frames(frames, SimpleNamespace(frames=seg.masks), names, count=4)
    (HERE / "images" / "usseg-plus.png").write_bytes(png)


def compounding() -> None:
    """P_us from true masks over the patient's true cartilage surface, and volume slices."""
    from ribpath.render.views import render_3d
    from ribpath.scene import Node
    from ribpath_compound import CompoundParams
    from ribpath_compound.figures import volume_slices
    from ribpath_compound.method import run_compound
    from ribpath_usseg import GroundTruthParams
    from ribpath_usseg.method import run_ground_truth

    scene = _unseen_patient(2400)
    inputs = {
        "sweep": scene.get("sweep").data,
        "gt_masks": scene.get("gt_sweep_masks").data,
        "gt_classes": scene.get("gt_sweep_classes").data,
    }
    seg = run_ground_truth(inputs, GroundTruthParams())
    out = run_compound({**seg, "sweep": inputs["sweep"]}, CompoundParams())
    (HERE / "images" / "compounding-slices.png").write_bytes(
        volume_slices(out["volume"], out["points"])
    )
    nodes = [
        scene.get("gt_cartilage_surface"),
        Node("us_points", "points", out["points"], "patient"),
    ]
    png = render_3d(nodes, title="P_us (true masks) over the true cartilage 2-5 surface")
    (HERE / "images" / "compounding-pus.png").write_bytes(png)


def dense_graph() -> None:
    """The template graph on P_ct and the patient graph on P_us, corresponding nodes joined:
    a sweep that saw 85 % of each cartilage, and one that saw its sternal 45 % (open ends)."""
    import numpy as np

    from ribpath.pipeline import run_source
    from ribpath.registry import Registry
    from ribpath.scene import label_names, labelled_points
    from ribpath_reg_dense_graph import DenseGraphParams
    from ribpath_reg_dense_graph.figures import graphs_png
    from ribpath_reg_dense_graph.method import run_dense_graph

    reg = Registry(only={"ribpath_phantom", "ribpath_align"})
    template = run_source(reg, "phantom.template", {"seed": 700, "spacing_mm": 4.0})
    patient = run_source(reg, "phantom.patient", {"seed": 701, "frames": 0})
    surface = patient.get("gt_cartilage_surface").data
    labels, names = np.asarray(surface.point_data["label"]), label_names(surface)
    sternum = np.isin(labels, [v for v, n in names.items() if n == "sternum"])
    fraction = np.asarray(surface.point_data["fraction"])
    moving = template.get("gt_cartilage_surface").data
    align = reg.method("alignment.sternum-pca")
    for name, keep in (
        ("dense-graph.png", fraction < 0.85),
        ("dense-graph-open-ends.png", sternum | (fraction < 0.45)),
    ):
        fixed = labelled_points(np.asarray(surface.points)[keep], labels[keep], names)
        initial, _ = reg.run_method(
            align, {"moving": moving, "fixed": fixed}, reg.make_params(align, {}, "f"), "f"
        )
        out = run_dense_graph(
            {"moving": moving, "fixed": fixed, "initial": initial["transform"]},
            DenseGraphParams(),
        )
        d = out["diagnostics"]
        png = graphs_png(
            initial["transform"].apply(np.asarray(moving.points)),
            np.asarray(fixed.points),
            initial["transform"].apply(np.array(d["g_ct"])),
            np.array(d["g_us"]),
            np.array(d["graph_edges"]),
            d["unsupported_nodes"],
        )
        (HERE / "images" / name).write_bytes(png)


def ct_real() -> None:
    """Both CT-extraction routes on the shared real CT: the report's overlay of each."""
    from ribpath.inputs import read_ct, read_labelmap
    from ribpath.registry import Registry
    from ribpath.scene import attach_label_names
    from ribpath_ct.figures import overlay_slices

    ct = read_ct(REAL_CT / "example_ct_dicom")
    seg, names = read_labelmap(REAL_CT / "example_seg_dicom.nii.gz")
    reg = Registry(only={"ribpath_ct"})
    for method_id in ("ct.threshold", "ct.labelmap"):
        method = reg.method(method_id)
        inputs = {"ct": ct, "segmentation": attach_label_names(seg, names)}
        out, _ = reg.run_method(method, inputs, reg.make_params(method, {}, "docs"), "docs")
        png = overlay_slices(ct, out["ct_labels"], out["cartilage_points"])
        (HERE / "images" / f"ct-real-{method_id.split('.')[1]}.png").write_bytes(png)


FIGURES = {
    "ct-real": ct_real,
    "face": register_face,
    "demo": demo,
    "phantom": phantom,
    "simulator": simulator,
    "usseg": usseg,
    "usseg-plus": usseg_plus,
    "compounding": compounding,
    "dense-graph": dense_graph,
}

if __name__ == "__main__":
    for name in sys.argv[1:] or list(FIGURES):
        FIGURES[name]()
