"""Optimal-step non-rigid ICP (Amberg et al. 2007): ``registration.nicp``.

Every template point (a subsample of P_ct, as the nodes of a k-nearest-neighbour graph) gets
its own affine transform; each step solves one sparse least-squares problem that balances
distance to the current closest fixed points against the stiffness of neighbouring transforms.
Stiffness falls along a schedule, from nearly rigid to locally flexible. Pairs farther apart
than ``gate_mm`` are ignored (partial coverage, outliers). Any other template point (a waypoint)
moves with the inverse-distance-weighted displacement of its nearest nodes.

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

from pydantic import Field

from ribpath import Method, Params, hookimpl


class NicpParams(Params):
    stiffness: tuple[float, ...] = Field(
        (20.0, 8.0, 3.0, 1.0, 0.5, 0.2),
        min_length=1,
        max_length=50,
        description="stiffness schedule, high (rigid) to low",
    )
    steps_per_stiffness: int = Field(3, ge=1, le=50, description="correspondence updates each")
    neighbours: int = Field(8, ge=2, le=32, description="k of the template's kNN graph")
    gamma: float = Field(1.0, gt=0, description="weight of translation vs linear part")
    gate_mm: float = Field(6.0, gt=0, le=200, description="ignore pairs farther apart (mm)")
    max_points: int = Field(2500, ge=50, le=20_000, description="graph nodes at most")
    grid_mm: float = Field(4.0, gt=0.2, le=20, description="spacing of the stored field (mm)")


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="registration.nicp",
            stage="registration",
            params=NicpParams,
            run="ribpath_reg_nicp.method:run_nicp",
            summary="optimal-step non-rigid ICP on a kNN graph, stiffness schedule, gating",
        )
    ]
