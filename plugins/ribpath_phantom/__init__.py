"""Synthetic thoraxes with exact ground truth: ``phantom.template`` and ``phantom.patient``.

``ribpath phantom template|patient --seed S -o DIR`` writes a scene. The same seed gives the same
anatomy (and the same bytes); a template and a patient with the same seed are the same person.

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path as FsPath
from typing import Any

from pydantic import Field, field_validator
from rich.console import Console

from ribpath import Method, Params, hookimpl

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
    bmode: bool = Field(
        True,
        description="simulate the sweep's B-mode frames (off: black frames with the same poses, "
        "masks and classes, without the costliest step; for work on true masks)",
    )
    pressure_mm: float = Field(
        1.5, ge=0, le=5, description="probe pressed into the skin by up to this much (mm)"
    )
    temporal_offset_ms: float = Field(
        0.0, ge=-200, le=200, description="tracking lags the images by this much (ms)"
    )
    tracking_noise_mm: float = Field(0.2, ge=0, le=5, description="tracking noise SD (mm)")
    tracking_noise_deg: float = Field(0.1, ge=0, le=5, description="tracking noise SD (deg)")


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="phantom.template",
            stage="source",
            params=PhantomParams,
            run="ribpath_phantom.method:run_template",
            summary="synthetic thorax CT (HU) with labels, cartilage surfaces and waypoints",
        ),
        Method(
            id="phantom.patient",
            stage="source",
            params=PatientParams,
            run="ribpath_phantom.method:run_patient",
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
