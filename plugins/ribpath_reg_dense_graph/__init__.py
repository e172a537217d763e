"""Dense skeleton-graph registration (paper §IV-B/C): ``registration.dense-graph``.

A template graph of about 245 nodes over the sternum (where the template shows it) and the
cartilage branches is fitted to P_ct by a geodesic self-organizing map (G_ct), carried by the
coarse alignment and fitted again to P_us (G_us); nodes correspond by construction. In both
fits a point is matched only to nodes of its own branch: its label on P_ct; on P_us, the
template branch its piece is paired with (``ribpath.branches``). The neighbourhood stays
geodesic over the whole graph. The compounded "fake sternum" does not enter the P_us fit (it is
a rectangle between the innermost cartilage ends, not the sternum's surface), nor P_ct's sternum
the P_ct fit, so both fits treat the branches' medial ends alike; the sternum's nodes follow the
branches. Each node gets the rigid transform (Kabsch) that maps its
neighbourhood of G_ct onto G_us: its ``rings``-ring along the graph plus every node within
``local_mm`` (a chain alone leaves the roll about its branch undefined); any template point
moves by the Gaussian-weighted blend of its nearest nodes' transforms. Nodes with fewer than
``min_support`` P_us points of their branch within ``support_mm`` of where the alignment put
them are unsupported: reported with their branches, no best-matching unit of the P_us fit, and
left out of their neighbours' local fits (they follow the supported nodes around them). Where
P_us covers a branch much shorter than the aligned template (``open_end_share``: a sweep that
stopped short of the lateral end), that end is open: G_ct is fitted again to the template
branch cut as long from its medial end as the sweep saw it, and the nodes past the cut are
unsupported, so both maps end alike where the sweep ended.

This module declares the methods; their code loads from ``method.py`` when one runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import Field, model_validator

from ribpath import Method, hookimpl
from ribpath.branches import PairingParams

if TYPE_CHECKING:
    from .som import Schedule


class DenseGraphParams(PairingParams):
    nodes: int = Field(245, ge=20, le=2000, description="template graph nodes (about)")
    epochs: int = Field(40, ge=1, le=1000, description="SOM epochs per fit")
    lr_start: float = Field(0.5, gt=0, le=1, description="SOM learning rate, first epoch")
    lr_end: float = Field(0.02, gt=0, le=1, description="SOM learning rate, last epoch")
    sigma_start_mm: float = Field(20.0, gt=0, le=500, description="geodesic radius, first")
    sigma_end_mm: float = Field(5.0, gt=0, le=500, description="geodesic radius, last epoch")
    sample: int = Field(2048, ge=16, le=1_000_000, description="points drawn per epoch")
    batch: int = Field(256, ge=1, le=100_000, description="points per best-match search")
    gate_mm: float = Field(12.0, gt=0, le=200, description="ignore points farther from a node")
    batch_steps: int = Field(
        3, ge=0, le=50, description="batch-map steps over all points that end each SOM fit"
    )
    us_sigma_start_mm: float = Field(
        5.0,
        gt=0,
        le=500,
        description="geodesic radius of the P_us fit's first epoch (it "
        "starts from the aligned G_ct, so it refines rather than unfolds)",
    )
    us_lr_start: float = Field(0.3, gt=0, le=1, description="learning rate, P_us fit, first")
    rings: int = Field(2, ge=1, le=20, description="N_reg: neighbourhood rings of a local fit")
    local_mm: float = Field(
        20.0, ge=0, le=200, description="nodes this near (any branch) join a node's local fit"
    )
    min_spread_mm: float = Field(
        3.0,
        ge=0,
        le=50,
        description="a local fit grows until its nodes spread this far (RMS) off one line",
    )
    blend_nodes: int = Field(12, ge=1, le=50, description="nearest nodes blended per point")
    blend_mm: float = Field(10.0, gt=0, le=200, description="Gaussian width of the blend (mm)")
    min_support: int = Field(5, ge=0, le=10_000, description="P_us points a node needs")
    support_mm: float = Field(
        10.0, gt=0, le=100, description="P_us points this near a node's aligned place support it"
    )
    open_end_share: float = Field(
        0.25,
        gt=0,
        le=1,
        description="a branch's lateral end is open (the sweep stopped short) where P_us misses "
        "this share of the aligned template branch's length",
    )
    grid_mm: float = Field(4.0, gt=0.2, le=20, description="spacing of the stored field (mm)")

    @model_validator(mode="after")
    def _decay(self) -> DenseGraphParams:
        if self.lr_end > self.lr_start or self.sigma_end_mm > self.sigma_start_mm:
            raise ValueError("learning rate and radius must decay (end <= start)")
        return self

    def schedule(self) -> Schedule:
        from .som import Schedule

        return Schedule(
            self.epochs,
            self.lr_start,
            self.lr_end,
            self.sigma_start_mm,
            self.sigma_end_mm,
            self.sample,
            self.batch,
            self.gate_mm,
            self.batch_steps,
        )


@hookimpl
def ribpath_methods() -> list[Method]:
    return [
        Method(
            id="registration.dense-graph",
            stage="registration",
            params=DenseGraphParams,
            run="ribpath_reg_dense_graph.method:run_dense_graph",
            summary="dense skeleton graph: geodesic SOM on P_ct then P_us, local rigid blend",
        )
    ]


@hookimpl
def ribpath_report_sections(scene: Any) -> list[Any]:
    """Dense graph: both graphs over their clouds, and which nodes had no support."""
    from .method import report_sections

    return report_sections(scene)
