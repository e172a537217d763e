"""Parameters of the path methods: the probe model they share, planning, transfer."""

from __future__ import annotations

from pydantic import Field, field_validator, model_validator

from ribpath import Params

from .window import Probe


class ProbeParams(Params):
    aperture_mm: float = Field(38.4, gt=0, le=100, description="probe aperture along the space")
    elevation_mm: float = Field(4.0, gt=0, le=30, description="beam thickness across the space")
    depth_mm: float = Field(
        30.0, gt=0, le=150, description="bone this far along the beam from the waypoint counts"
    )
    max_shadow: float = Field(
        0.5, ge=0, le=1, description="largest share of the aperture that may meet bone"
    )

    def probe(self, margin_mm: float = 0.0) -> Probe:
        return Probe(
            self.aperture_mm, self.elevation_mm, self.depth_mm, 32, self.max_shadow, margin_mm
        )


class PlanParams(Params):
    spaces: dict[str, int] = Field(
        {"2-3": 2, "3-4": 3, "4-5": 4},
        description="waypoints per intercostal space 'upper-lower' (cartilage numbers); "
        "a space not in view is skipped",
    )
    waypoints: int = Field(
        3,
        ge=1,
        le=10,
        description="on a side with none of 'spaces' in view (a partial template), every space "
        "between consecutive cartilages in view gets this many waypoints",
    )
    posterior: tuple[float, float, float] = Field(
        (0.0, 1.0, 0.0), description="into the body in the template frame (LPS: +y)"
    )

    @field_validator("spaces")
    @classmethod
    def _spaces(cls, v: dict[str, int]) -> dict[str, int]:
        for key, n in v.items():
            a, sep, b = key.partition("-")
            if not (sep and a.isdigit() and b.isdigit()) or not 1 <= n <= 10:
                raise ValueError(f"space {key!r}: need 'upper-lower' numbers and 1-10 waypoints")
        return v


class TransferParams(ProbeParams):
    radius_mm: float = Field(20.0, gt=0, le=100, description="sphere of the local rigid fit")
    max_radius_mm: float = Field(40.0, gt=0, le=200, description="grow the sphere up to this")
    min_points: int = Field(30, ge=3, le=100_000, description="template points a fit needs")
    bounding_only: bool = Field(
        True, description="fit only the space's two bounding cartilages (labelled clouds)"
    )
    max_fit_mm: float = Field(
        2.0, gt=0, le=50, description="flag 'non_rigid' when the fit's RMS residual is above"
    )
    refine_mm: float = Field(
        4.0,
        ge=0,
        le=20,
        description="fit each bounding cartilage by translation onto the patient points within "
        "this of it and move the waypoint by their mean (0: the registration's place)",
    )
    slide_mm: float = Field(
        20.0,
        ge=0,
        le=100,
        description="move a waypoint out along its space, by at most this, where the sweep "
        "shows a bounding cartilage reaching farther than the registered one (0: never)",
    )
    search_mm: float = Field(
        1.5,
        ge=0,
        le=20,
        description="where the patient's cloud shows too much of the probe's aperture on bone, "
        "move the waypoint along its space, by at most this, to the nearest place it shows "
        "the probe in its window (0: never)",
    )
    start_margin_mm: float | None = Field(
        None,
        ge=0,
        le=50,
        description="flag 'medial_of_sweep' a waypoint less than this farther from the "
        "sternum than where the sweep shows both its bounding cartilages begin (unset: half "
        "the elevation, the half width of the probe's centre line, which nearer the start "
        "meets the cartilages where they join the sternum)",
    )
    end_reach_mm: float = Field(
        5.0,
        ge=0,
        le=100,
        description="flag 'lateral_of_sweep' a waypoint more than this beyond where the sweep "
        "shows the first of its two bounding cartilages end; where the registered cartilage "
        "reaches more than this past that end (the sweep stopped short of it), a waypoint "
        "any way beyond it",
    )
    support_mm: float = Field(
        3.0, gt=0, le=50, description="a moved point is observed when P_us is this near"
    )
    min_support: float = Field(
        0.4, ge=0, le=1, description="share of each bounding cartilage's moved points observed"
    )
    max_shadow: float = Field(
        0.3,
        ge=0,
        le=1,
        description="largest share of the aperture that may meet bone in P_us: below the "
        "window's own 0.5, since the waypoint carries the registration's error",
    )
    min_piece_points: int = Field(
        1,
        ge=1,
        le=100_000,
        description="the window check counts P_us bone only on pieces (points linked within "
        "2 mm) of at least this many points, so that specks of false cartilage in a space "
        "are no bone; 20 halves CUS-Net's false alarms but lets some truly-off waypoints "
        "through (1: every point counts)",
    )
    margin_mm: float = Field(
        1.5,
        ge=0,
        le=20,
        description="the window check widens the beam by this on each side: P_us holds only "
        "the front of each cartilage, not the edges a beam can graze",
    )

    @model_validator(mode="after")
    def _radii(self) -> TransferParams:
        if self.max_radius_mm < self.radius_mm:
            raise ValueError("max_radius_mm must be at least radius_mm")
        return self


class EvaluationParams(ProbeParams):
    pass
