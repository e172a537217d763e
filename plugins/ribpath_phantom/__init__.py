"""Synthetic thoraxes with exact ground truth: ``phantom.template`` and ``phantom.patient``.

``ribpath phantom template|patient --seed S -o DIR`` writes a scene. The same seed gives the same
anatomy (and the same bytes); a template and a patient with the same seed are the same person.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import SimpleITK as sitk
from pydantic import Field, field_validator
from rich.console import Console

from ribpath import Method, Params, hookimpl
from ribpath.scene import Node

from .anatomy import Anatomy, SmoothField, body_to_robot, label_names, sample_subject
from .ct import render_ct
from .sweep import simulate_sweep
from .truth import cartilage_surface, waypoints

console = Console(stderr=True)


class PhantomParams(Params):
    spacing_mm: tuple[float, float, float] = Field(
        (1.0, 1.0, 1.0), description="CT voxel spacing x, y, z (mm); one number for isotropic"
    )
    variation: float = Field(
        1.0, ge=0, le=2, description="inter-patient variation: 0 = the mean anatomy, 1 = cohort"
    )
    deformation_mm: float = Field(
        3.0, ge=0, le=10, description="RMS of the smooth random displacement field (mm)"
    )
    noise: bool = Field(True, description="add CT noise (the subject's 10-25 HU SD)")

    @field_validator("spacing_mm", mode="before")
    @classmethod
    def _isotropic(cls, v: Any) -> Any:
        if isinstance(v, int | float):
            v = (v, v, v)
        if isinstance(v, str):
            v = tuple(float(x) for x in v.split(","))
            v = v * 3 if len(v) == 1 else v
        if any(not 0.3 <= float(x) <= 5.0 for x in v):
            raise ValueError("each spacing must be between 0.3 and 5 mm")
        return v


class PatientParams(PhantomParams):
    tilt_deg: float = Field(15.0, ge=0, le=45, description="pose: tilt about x and y up to (deg)")
    yaw_deg: float = Field(15.0, ge=0, le=180, description="pose: turn about the vertical (deg)")
    ct: bool = Field(False, description="also write the patient's CT (for debugging)")
    frames: int = Field(2400, ge=0, le=20_000, description="sweep frames at 30 fps (0: no sweep)")
    pressure_mm: float = Field(
        1.5, ge=0, le=5, description="probe pressed into the skin by up to this much (mm)"
    )
    temporal_offset_ms: float = Field(
        0.0, ge=-200, le=200, description="tracking lags the images by this much (ms)"
    )
    tracking_noise_mm: float = Field(0.2, ge=0, le=5, description="tracking noise SD (mm)")
    tracking_noise_deg: float = Field(0.1, ge=0, le=5, description="tracking noise SD (deg)")


def make_anatomy(seed: int, variation: float = 1.0, deformation_mm: float = 3.0) -> Anatomy:
    """The anatomy of subject ``seed`` in its body frame."""
    rng = np.random.default_rng([seed, 0])
    subject = sample_subject(rng, variation)
    return Anatomy(subject, SmoothField.sample(rng, deformation_mm))


def _posed(img: sitk.Image, pose: np.ndarray) -> sitk.Image:
    """The same voxels, placed in another frame through the image geometry (no resampling)."""
    r, t = pose[:3, :3], pose[:3, 3]
    img.SetOrigin(tuple(float(v) for v in r @ np.array(img.GetOrigin()) + t))
    img.SetDirection(tuple(float(v) for v in r.reshape(-1)))
    return img


def _nodes(
    p: PhantomParams, anatomy: Anatomy, frame: str, pose: np.ndarray, with_ct: bool, prefix: str
) -> list[Node]:
    table = {**anatomy.subject.table(), "seed": p.seed, "pose": pose.round(9).tolist()}
    nodes = [
        Node("gt_cartilage_surface", "points", cartilage_surface(anatomy, pose), frame),
        Node("gt_waypoints", "path", waypoints(anatomy, pose), frame),
        Node("gt_anatomy", "table", table),
    ]
    if with_ct:
        ct, labels = render_ct(anatomy, p.spacing_mm, np.random.default_rng([p.seed, 2]), p.noise)
        meta = {"units": "HU", "space": "LPS"}
        nodes.insert(0, Node(f"{prefix}ct", "image", _posed(ct, pose), frame, meta))
        names = {str(k): v for k, v in label_names().items()}
        nodes.insert(
            1, Node("gt_labels", "labelmap", _posed(labels, pose), frame, {"labels": names})
        )
    return nodes


def run_template(inputs: Mapping[str, Any], p: PhantomParams) -> dict[str, Any]:
    """A CT template scene: CT in HU, labelmap, true cartilage surfaces, the 18 waypoints."""
    anatomy = make_anatomy(p.seed, p.variation, p.deformation_mm)
    return {"nodes": _nodes(p, anatomy, "template", np.eye(4), True, "")}


def run_patient(inputs: Mapping[str, Any], p: PatientParams) -> dict[str, Any]:
    """A patient in the robot frame at a random rigid pose, with its ground truth and sweep."""
    pose = body_to_robot(np.random.default_rng([p.seed, 1]), p.tilt_deg, p.yaw_deg)
    anatomy = make_anatomy(p.seed, p.variation, p.deformation_mm)
    nodes = _nodes(p, anatomy, "patient", pose, p.ct, "patient_")
    if p.frames:
        rng = np.random.default_rng([p.seed, 3])
        sim = simulate_sweep(
            anatomy,
            pose,
            p.frames,
            rng,
            pressure_mm=rng.uniform(0, p.pressure_mm),
            temporal_offset_s=p.temporal_offset_ms / 1000,
            noise_mm=p.tracking_noise_mm,
            noise_deg=p.tracking_noise_deg,
            tracking_rng=np.random.default_rng([p.seed, 4]),
        )
        nodes += [
            Node("sweep", "sweep", sim.sweep, "patient"),
            Node("gt_sweep_masks", "sweep", sim.masks, "patient"),
            Node("gt_sweep_classes", "table", sim.classes),
        ]
    return {"nodes": nodes}


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="phantom.template",
            stage="source",
            params=PhantomParams,
            run=run_template,
            summary="synthetic thorax CT (HU) with labels, cartilage surfaces and waypoints",
        ),
        Method(
            id="phantom.patient",
            stage="source",
            params=PatientParams,
            run=run_patient,
            summary="synthetic patient in the robot frame with its ground truth",
        ),
    ]


def _command(method_id: str):
    def handler(args: argparse.Namespace, registry: Any) -> int:
        from ribpath.pipeline import parse_sets, run_source

        values: dict[str, Any] = {"seed": args.seed, **parse_sets(args.set)}
        if args.spacing:
            values["spacing_mm"] = args.spacing
        if getattr(args, "frames", None) is not None:
            values["frames"] = args.frames
        with console.status(f"making {method_id} seed {args.seed}"):
            scene = run_source(registry, method_id, values, f"phantom {method_id.split('.')[1]}")
            scene.save(FsPath(args.output), replace=args.force)
        console.print(f"{method_id} seed {args.seed}: {len(scene)} nodes, wrote {args.output}")
        return 0

    return handler


@hookimpl
def ribpath_cli(commands: Any) -> None:
    for what, help_ in (
        ("template", "a synthetic CT template scene with ground truth"),
        ("patient", "a synthetic patient scene (robot frame) with ground truth"),
    ):
        p = commands.add(what, help_, _command(f"phantom.{what}"), parent="phantom")
        p.add_argument("--seed", type=int, default=0, help="subject seed")
        p.add_argument("-o", "--output", required=True, help="output scene folder")
        p.add_argument("--force", action="store_true", help="replace a scene already there")
        p.add_argument("--spacing", help="CT spacing in mm: one number or x,y,z")
        if what == "patient":
            p.add_argument("--frames", type=int, help="sweep frames (default 2400; 0: none)")
        p.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE")
