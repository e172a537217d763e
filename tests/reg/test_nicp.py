"""registration.nicp fits a deformed surface and moves points between its nodes with it."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv
from scipy.spatial import cKDTree

from ribpath.errors import MethodError
from ribpath.registry import Registry


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry(only={"ribpath_reg_nicp"})


def _sheet(n: int, seed: int) -> np.ndarray:
    u = np.random.default_rng(seed).uniform(-80, 80, (n, 2))
    return np.column_stack([u[:, 0], 5 * np.sin(u[:, 0] / 20) + 3 * np.cos(u[:, 1] / 15), u[:, 1]])


def _warp(p: np.ndarray) -> np.ndarray:
    return p + 4.0 * np.sin(p[:, [1, 2, 0]] / 35.0)


def _run(registry, moving, fixed, **values):
    m = registry.method("registration.nicp")
    out, _ = registry.run_method(
        m,
        {"moving": pv.PolyData(moving), "fixed": pv.PolyData(fixed)},
        registry.make_params(m, values, "t"),
        "t",
    )
    return out


def test_fits_a_deformed_surface(registry):
    moving = _sheet(2000, 0)
    fixed = _warp(_sheet(4000, 1))  # other samples of the same warped sheet
    out = _run(registry, moving, fixed)
    assert out["diagnostics"]["residual_mm"] < 0.5
    before = np.linalg.norm(moving - _warp(moving), axis=1).mean()
    after = np.linalg.norm(np.asarray(out["moved"].points) - _warp(moving), axis=1).mean()
    assert after < 0.85 * before  # sliding along the surface is not observable
    probe = _sheet(30, 2)  # points between the nodes move like their neighbours
    assert (
        np.abs(out["transform"].apply(probe) - _warp(probe)).mean()
        < 0.7 * np.abs(probe - _warp(probe)).mean()
    )


def test_gating_ignores_far_outliers(registry):
    moving = _sheet(1500, 3)
    outliers = np.random.default_rng(5).uniform(-80, 80, (90, 3)) + np.array([0.0, 200.0, 0.0])
    fixed = np.concatenate([_sheet(3000, 4), outliers])
    out = _run(registry, moving, fixed)
    assert out["diagnostics"]["residual_mm"] < 1.0


def test_tiny_clouds_are_refused(registry):
    with pytest.raises(MethodError, match="at least 10"):
        _run(registry, np.zeros((4, 3)), _sheet(100, 0))


def test_a_part_with_no_partner_within_the_gate_keeps_its_place(registry):
    """A template part the sweep never saw (here a second sheet 150 mm away, its own component
    of the node graph) has no data term: it stays where it is instead of making the system
    singular."""
    near = _sheet(1200, 6)
    far = _sheet(400, 7) + np.array([0.0, 150.0, 0.0])
    fixed = _sheet(3000, 8) + np.array([0.0, 1.0, 0.0])
    out = _run(registry, np.concatenate([near, far]), fixed)
    moved = np.asarray(out["moved"].points)
    assert np.isfinite(moved).all()
    assert np.abs(moved[len(near) :] - far).max() < 1e-3
    assert cKDTree(fixed).query(moved[: len(near)])[0].mean() < 0.5
