"""The code behind ribpath_reg_cpd's methods (imported when one runs)."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from ribpath.geometry import check_cloud, field_bounds
from ribpath.scene import DisplacementFieldTransform, LinearTransform
from ribpath_reg_cpd import CpdParams

from .cpd import cpd_nonrigid, nearest_residual

MIN_POINTS = 10


def check_clouds(moving: np.ndarray, fixed: np.ndarray) -> str:
    """Refuse unusable clouds; return a warning for clouds that look like metres."""
    check_cloud(moving, "moving", MIN_POINTS)
    check_cloud(fixed, "fixed", MIN_POINTS)
    extent = max(np.ptp(moving, axis=0).max(), np.ptp(fixed, axis=0).max())
    if extent < 5.0:
        message = (
            f"clouds span only {extent:.3g} units: ribpath works in millimetres (are these metres?)"
        )
        warnings.warn(message, stacklevel=2)
        return message
    return ""


def _native_start(initial: Any) -> dict[str, np.ndarray]:
    """The start's own record, so the field's ``native`` reproduces the whole map."""
    if isinstance(initial, LinearTransform):
        return {"initial": initial.matrix}
    return {f"initial.{k}": v for k, v in getattr(initial, "native", {}).items()}


def run_cpd(inputs: Mapping[str, Any], p: CpdParams) -> dict[str, Any]:
    """Register ``moving`` onto ``fixed`` non-rigidly, starting from ``initial`` when given."""
    initial = inputs.get("initial") or LinearTransform.identity()
    moving0 = np.asarray(inputs["moving"].points, float)
    fixed = np.asarray(inputs["fixed"].points, float)
    warning = check_clouds(moving0, fixed)
    moving = initial.apply(moving0)
    if moving.shape == fixed.shape and np.allclose(moving, fixed, atol=1e-9):
        transform, moved, iterations, sigma2 = initial, moving, 0, 0.0
    else:
        fit = cpd_nonrigid(
            moving, fixed, p.beta, p.lam, p.w, p.max_iterations, p.tolerance, p.max_points, p.rank
        )
        moved = fit(moving)
        lower, upper = field_bounds(moving0)  # a little beyond the template cloud
        transform = DisplacementFieldTransform.from_function(
            lambda q: fit(initial.apply(q)),
            lower,
            upper,
            p.grid_mm,
            native={
                **_native_start(initial),
                "centre": fit.centre,
                "scale": np.array(fit.scale),
                "basis": fit.basis,
                "weights": fit.weights,
                "beta": np.array(fit.beta),
            },
        )
        iterations, sigma2 = fit.iterations, fit.sigma2
    out_poly = inputs["moving"].copy()  # keeps labels and other point/field arrays
    out_poly.points = moved
    diagnostics: dict[str, Any] = {
        "iterations": iterations,
        "sigma2_mm2": float(sigma2),
        "residual_mm": nearest_residual(moved, fixed),
    }
    if warning:
        diagnostics["warning"] = warning
    return {"transform": transform, "moved": out_poly, "diagnostics": diagnostics}
