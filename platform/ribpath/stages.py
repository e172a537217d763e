"""The stages of the chain: what each reads and writes, its params base, and the Method type.

A stage names its inputs and outputs as *ports*; each port is bound to a well-known scene node
id (listed in docs/formats.md), so independently written methods fit together. A method only
sees plain data (``inputs[port]``) and returns plain data (``outputs[port]``); the host moves it
in and out of the scene, validates it and records provenance.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import UnionType
from typing import Any, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Params(BaseModel):
    """Base of every method's parameters: unknown names are errors, values are checked;
    NaN and infinity are refused, and so is a boolean where a number (or none) is asked for."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_bool_numbers(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for name, value in data.items():
                field = cls.model_fields.get(name)
                kind = field.annotation if field else None
                # a number, or a number or none (``float | None``); not a tuple or dict of them
                kinds = set(get_args(kind)) if get_origin(kind) in (Union, UnionType) else {kind}
                if isinstance(value, bool) and kinds & {int, float} and bool not in kinds:
                    raise ValueError(f"{name}: expected a number, got {value}")
        return data

    seed: int = Field(0, ge=0, description="seed for every random choice the method makes")


@dataclass(frozen=True)
class Port:
    """One input or output of a stage, bound to a scene node id."""

    node: str
    kind: str
    frame: str = "none"
    optional: bool = False


@dataclass(frozen=True)
class Stage:
    """A step of the chain; ``inputs``/``outputs`` map port names to nodes."""

    name: str
    summary: str
    inputs: dict[str, Port]
    outputs: dict[str, Port]


@dataclass(frozen=True)
class Method:
    """One implementation of a stage, contributed by a plugin through ``ribpath_methods``.

    ``run(inputs, params)`` gets the stage's input ports as plain data and returns a dict of
    output ports; it may add ``"metrics"`` (dict of numbers, e.g. against ground truth),
    ``"diagnostics"`` (iterations, residuals), both recorded with the step, and ``"meta"``
    (``{port: dict}``, merged into the output node's meta, e.g. a labelmap's label names).

    ``run`` is the function or, better, its import path ``"package.module:function"``: the
    module is imported only when the method first runs, so listing plugins, ``--help`` and
    ``--version`` never load a plugin's heavy dependencies (torch, open3d, ...).
    """

    id: str
    stage: str
    params: type[Params]
    run: Callable[[Mapping[str, Any], Any], dict[str, Any]] | str
    summary: str = ""
    plugin: str = field(default="", compare=False)
    version: str = field(default="", compare=False)

    def load(self) -> Callable[[Mapping[str, Any], Any], dict[str, Any]]:
        """The run function, importing its module now when ``run`` is an import path."""
        if not isinstance(self.run, str):
            return self.run
        module, _, name = self.run.partition(":")
        target: Any = importlib.import_module(module)
        for part in name.split("."):
            target = getattr(target, part)
        return target


def _s(name: str, summary: str, inputs: dict, outputs: dict) -> Stage:
    return Stage(name, summary, inputs, outputs)


STAGES: dict[str, Stage] = {
    s.name: s
    for s in [
        _s(
            "source",
            "make a scene from nothing but a seed (e.g. the phantom)",
            {},
            {},
        ),
        _s(
            "ct_extraction",
            "CT in HU -> labelled cartilage points, bone mesh, labels",
            {
                "ct": Port("ct", "image", "template"),
                "segmentation": Port("ct_segmentation", "labelmap", "template", optional=True),
                "gt_labels": Port("template_gt_labels", "labelmap", "template", optional=True),
                "gt_cartilage_surface": Port(
                    "template_gt_cartilage_surface", "points", "template", optional=True
                ),
            },
            {
                "cartilage_points": Port("cartilage_points", "points", "template"),
                "bone_mesh": Port("bone_mesh", "mesh", "template", optional=True),
                "ct_labels": Port("ct_labels", "labelmap", "template", optional=True),
            },
        ),
        _s(
            "path_planning",
            "labelled cartilage points -> intercostal waypoints",
            {
                "cartilage_points": Port("cartilage_points", "points", "template"),
                "gt_waypoints": Port("template_gt_waypoints", "path", "template", optional=True),
            },
            {"waypoints": Port("template_waypoints", "path", "template")},
        ),
        _s(
            "us_segmentation",
            "B-mode sweep -> per-frame masks and classes",
            {
                "sweep": Port("sweep", "sweep", "patient"),
                "gt_masks": Port("gt_sweep_masks", "sweep", "patient", optional=True),
                "gt_classes": Port("gt_sweep_classes", "table", optional=True),
            },
            {"masks": Port("us_masks", "sweep", "patient"), "classes": Port("us_classes", "table")},
        ),
        _s(
            "compounding",
            "tracked frames + masks -> volume and cartilage points P_us",
            {
                "sweep": Port("sweep", "sweep", "patient"),
                "masks": Port("us_masks", "sweep", "patient"),
                "classes": Port("us_classes", "table"),
                "gt_surface": Port("gt_cartilage_surface", "points", "patient", optional=True),
            },
            {
                "volume": Port("us_volume", "image", "patient", optional=True),
                "points": Port("us_points", "points", "patient"),
            },
        ),
        _s(
            "alignment",
            "coarse template -> patient alignment (rigid, or rigid per costal arch)",
            {
                "moving": Port("cartilage_points", "points", "template"),
                "fixed": Port("us_points", "points", "patient"),
            },
            {"transform": Port("alignment", "transform", "none")},
        ),
        _s(
            "registration",
            "template -> patient registration of the cartilage clouds",
            {
                "moving": Port("cartilage_points", "points", "template"),
                "fixed": Port("us_points", "points", "patient"),
                "initial": Port("alignment", "transform", "none", optional=True),
            },
            {
                "transform": Port("transform", "transform", "none"),
                "moved": Port("registered_points", "points", "patient"),
            },
        ),
        _s(
            "path_transfer",
            "template waypoints -> patient waypoints through a transform",
            {
                "waypoints": Port("template_waypoints", "path", "template"),
                "moving": Port("cartilage_points", "points", "template"),
                "transform": Port("transform", "transform", "none"),
                "fixed": Port("us_points", "points", "patient", optional=True),
            },
            {"waypoints": Port("patient_waypoints", "path", "patient")},
        ),
        _s(
            "evaluation",
            "score the chain against ground truth when the scene has it",
            {
                "waypoints": Port("patient_waypoints", "path", "patient"),
                "gt_waypoints": Port("gt_waypoints", "path", "patient", optional=True),
                "moved": Port("registered_points", "points", "patient", optional=True),
                "gt_surface": Port("gt_cartilage_surface", "points", "patient", optional=True),
                "transform": Port("transform", "transform", "none", optional=True),
                "template_gt_surface": Port(
                    "template_gt_cartilage_surface", "points", "template", optional=True
                ),
            },
            {"table": Port("evaluation", "table")},
        ),
    ]
}

CHAIN = [s for s in STAGES if s != "source"]
"""Stage names in chain order (``--until`` counts along this)."""
