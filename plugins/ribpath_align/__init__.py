"""Coarse alignment of the template cloud onto the patient cloud: ``alignment.sternum-pca``.

Each cloud (cartilages 2-5 and the sternum beside them) gets a frame on its own plane of
left-right symmetry, found by fitting the cloud's mirror image back onto it, left side onto
right (``symmetry.py``; the guesses start from its two widest principal axes). A costal arch
repeats every cartilage level, so a rigid fit free to turn in the chest's plane can leave one
side a whole level off and still pair well; a person's two arches mirror each other far more
closely than two people's match, so the fit keeps one plane on the other: it may turn about
the plane's normal and move, nothing else. The eight signed maps between the two frames' in-
plane axes (which is cranio-caudal is ambiguous in a sweep's partial view) are the
hypotheses. Each is refined by that planar ICP of the patient cloud onto the template (what a
sweep saw is a part of the template, so every observed point has a partner, not the reverse),
its pairs reaching 3 ``gate_mm``, and scored by the fraction of moved template points with a
partner within ``gate_mm``. A point that names its part (left, right, sternum, or a side's
cartilage level: a template's branches, and P_us where the sweep named the spaces its lines
followed) pairs only within that part, in the fit and in the score, so a fit a level off finds
no partners; no centroid decides, since a sweep's coverage
(how much of cartilages 1 and 6 it crossed, how long its lines ran) moves a part's centroid by
up to a cartilage level. The best is also started half a level off; the six best starts go
on with pairs reaching 1 and 0.5 ``gate_mm``, and the best of those wins. Where both clouds
name their sides, each costal arch is then refitted on its own from that whole-chest fit and
the two motions blend across the midline (``sides.py``): the transform is then a displacement
field, since two people's arches differ by more than one rigid motion can take up.
Every registration method starts from it, so the patient may lie at any pose under the robot.

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

from pydantic import Field

from ribpath import Method, Params, hookimpl


class AlignParams(Params):
    gate_mm: float = Field(8.0, gt=0, le=100, description="a moved point is matched within this")
    branches: tuple[int, ...] = Field(
        (2, 3, 4, 5),
        description="cartilage numbers of a labelled template the alignment uses (the others, "
        "e.g. 1 and 6, a sweep sees only in part)",
    )
    icp_iterations: int = Field(
        40, ge=0, le=500, description="planar ICP iterations per hypothesis and stage"
    )
    shift_mm: float = Field(
        15.0,
        ge=0,
        le=100,
        description="the best hypothesis is also started this far off, across the symmetry "
        "plane and along the chest (eight starts; 0: none), about half a cartilage level",
    )
    max_points: int = Field(4000, ge=100, le=100_000, description="points per cloud used")
    per_side: bool = Field(
        True,
        description="refit each costal arch from the whole-chest fit and blend the two across "
        "the midline (a displacement field) where both clouds name their sides; off: one rigid "
        "transform",
    )
    blend_mm: float = Field(
        15.0, gt=0, le=100, description="width over which the two arches' motions blend"
    )
    grid_mm: float = Field(4.0, gt=0.2, le=20, description="spacing of the stored field (mm)")


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="alignment.sternum-pca",
            stage="alignment",
            params=AlignParams,
            run="ribpath_align.method:run_align",
            summary="symmetry-plane frames as hypotheses, refined by planar ICP, best score wins",
        )
    ]
