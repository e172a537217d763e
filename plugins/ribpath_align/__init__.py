"""Coarse rigid alignment of the template cloud onto the patient cloud: ``alignment.sternum-pca``.

Both clouds get a PCA frame (cartilages 2-5 and the sternum beside them: widest left-right,
then cranio-caudal, thinnest antero-posterior). The proper rotations that map one frame onto
the other are the hypotheses: the signs of the axes are ambiguous, and so is the order of the
first two, since a chest's cartilages span about as much left-right as cranio-caudally and a
sweep's partial view can swap them (eight in all). Each is refined by a short rigid ICP of
the patient cloud onto the template (what a sweep saw is a part of the template, so every
observed point has a partner, not the reverse) and scored by the fraction of moved points with
a partner within ``gate_mm``, less a penalty when labels both clouds carry (sternum, L2..R5,
left, right) land away from their namesakes; with three or more shared labels a fit of their
centroids is one more hypothesis. The best is started again half a level off in the chest's
plane (ICP can settle a whole cartilage level off), and the best of all wins; every
registration method starts from it, so the patient may lie at any pose under the robot.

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
    icp_iterations: int = Field(40, ge=0, le=500, description="ICP refinement per hypothesis")
    shift_mm: float = Field(
        15.0,
        ge=0,
        le=100,
        description="the best hypothesis is also started this far off in the chest's plane "
        "(eight starts; 0: none), about half a cartilage level",
    )
    max_points: int = Field(4000, ge=100, le=100_000, description="points per cloud used")


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="alignment.sternum-pca",
            stage="alignment",
            params=AlignParams,
            run="ribpath_align.method:run_align",
            summary="PCA frames and label centroids as hypotheses, refined by ICP, best score wins",
        )
    ]
