"""Validated plate cases (``dim = 2``, SPEC "2D"): plane stress, SI units, every error naming its field.

A plate case is TOML like the bar cases, with ``dim = 2`` at the top; ``cases/plate_wave.toml``
and ``cases/plate_point_source.toml`` hold SPEC's two plate benchmarks.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from pdfe.cases.bar import ArlequinCfg
from pdfe.cases.base import CaseBase, MetricsCfg, SchwarzBase
from pdfe.cases.base import Strict as _Strict
from pdfe.cases.budget import check_run


class PlateMaterial(_Strict):
    """Linear elastic, plane stress; bond-based PD implies nu = 1/3."""

    E: float = Field(gt=0, description="Young's modulus (Pa)")
    rho: float = Field(gt=0, description="mass density (kg/m^3)")
    nu: float = Field(1.0 / 3.0, gt=-1.0, lt=0.5, description="Poisson's ratio of the FE model (PD's is 1/3)")
    G0: float | None = Field(
        None,
        gt=0,
        description="fracture energy (J/m^2): given, the PD bonds follow the PMB law and break at the critical "
        "stretch s0 = sqrt(4 pi G0 / (9 E delta)) (docs/fracture.md); absent: the linearised elastic plate",
    )


class PlateGeometry(_Strict):
    """Plate [x0, x0 + Lx] x [y0, y0 + Ly] (m) of thickness h (m), (x0, y0) = ``origin``; the edge x = x0 is
    fixed unless ``fixed_edge = "none"``."""

    Lx: float = Field(gt=0, description="length in x (m)")
    Ly: float = Field(gt=0, description="width in y (m)")
    h: float = Field(gt=0, description="thickness (m)")
    periodic_y: bool = Field(False, description="periodic in y with period Ly (the pulse stays plane)")
    origin: list[float] | None = Field(
        None, min_length=2, max_length=2, description="the lower-left corner (x0, y0) (m); default (0, 0)"
    )
    fixed_edge: Literal["x0", "none"] | None = Field(
        None, description="'x0': the edge x = x0 is fixed (the default); 'none': every edge is free"
    )

    @property
    def x0(self) -> float:
        """x of the plate's left edge (m)."""
        return 0.0 if self.origin is None else float(self.origin[0])

    @property
    def y0(self) -> float:
        """y of the plate's lower edge (m)."""
        return 0.0 if self.origin is None else float(self.origin[1])

    @property
    def fixed_x0(self) -> bool:
        """True when the edge x = x0 is fixed."""
        return self.fixed_edge != "none"


class PlateDrive(_Strict):
    """Prescribed u_x(t) = amplitude exp(-((t - t0) / tau)^2) (m) on the nodes within ``depth`` of x = Lx
    (PD: the horizon delta; FE: the edge nodes); u_y is free."""

    amplitude: float = Field(description="A (m)")
    tau: float = Field(gt=0, description="pulse width tau (s)")
    t0: float = Field(ge=0, description="pulse centre t0 (s)")


class PointSource(_Strict):
    """Body force density b_x = B exp(-(r / r0)^2) exp(-((t - t0) / tau)^2) (N/m^3) about (xc, yc)."""

    B: float = Field(description="peak force density (N/m^3)")
    xc: float = Field(description="centre x (m)")
    yc: float = Field(description="centre y (m)")
    r0: float = Field(gt=0, description="radius r0 (m)")
    tau: float = Field(gt=0, description="duration tau (s)")
    t0: float = Field(ge=0, description="time of the peak t0 (s)")


#: largest spacing (s) of the snapshots over metrics.late_window (SPEC "2D": every step or at most 1e-5 s apart)
LATE_SPACING = 1e-5

Edge = Literal["left", "right", "bottom", "top"]
#: each edge as (axis, side): the coordinate that is extreme there and which extreme
EDGES: dict[str, tuple[int, int]] = {"left": (0, -1), "right": (0, 1), "bottom": (1, -1), "top": (1, 1)}


class EdgeTractionCfg(_Strict):
    """A normal traction on an edge: in PD the body force sigma / dx on the edge's outermost row of nodes
    (sigma dx h per node), in FE the facet load sigma on the edge."""

    edge: Edge = Field(description="'left', 'right', 'bottom' or 'top'")
    sigma: float = Field(description="normal traction (Pa), positive outward (tension)")
    ramp: float = Field(0.0, ge=0, description="0: a step at t = 0; else the time (s) over which it rises linearly")


class PlateLoading(_Strict):
    """A prescribed edge motion, a body-force source and/or edge tractions."""

    drive: PlateDrive | None = None
    source: PointSource | None = None
    tractions: list[EdgeTractionCfg] | None = Field(
        None, description="normal tractions on edges ([[loading.tractions]])"
    )


class CrackSegment(_Strict):
    """A pre-existing crack: the straight segment from (x0, y0) to (x1, y1) (m); the PD bonds crossing it
    are broken at t = 0 (docs/fracture.md: a bond through an end point is cut, one along the line is not)."""

    x0: float = Field(description="start x (m)")
    y0: float = Field(description="start y (m)")
    x1: float = Field(description="end x (m)")
    y1: float = Field(description="end y (m)")

    @model_validator(mode="after")
    def _has_length(self) -> CrackSegment:
        if self.x0 == self.x1 and self.y0 == self.y1:
            raise ValueError(f"crack segment ({self.x0}, {self.y0}) -> ({self.x1}, {self.y1}) has zero length")
        return self


class PlateFE(_Strict):
    """Structured FE mesh of square elements of size dx (m), or a mesh file (meshio)."""

    dx: float = Field(gt=0, description="element size (m)")
    element: Literal["quad", "tri"] = Field(
        "quad", description="bilinear quadrilaterals (2 x 2 Gauss) or linear triangles"
    )


class PlatePD(_Strict):
    """Uniform square PD grid of spacing dx (m), horizon delta = horizon_factor dx."""

    dx: float = Field(gt=0, description="grid spacing (m)")
    horizon_factor: float = Field(3.015, ge=1.0, le=10.0, description="delta / dx")
    partial_areas: bool = Field(True, description="partial-area factors beta for bonds cut by the horizon")
    micromodulus: Literal["standard", "paper"] = Field(
        "standard",
        description=(
            "'standard': c = 9E/(pi h delta^3) (the long-wave moduli of plane stress); "
            "'paper': eq. 19 as printed (twice as stiff)"
        ),
    )
    calibration: Literal["none", "C11", "isotropic"] = Field(
        "none",
        description="scale the bonds so that the lattice's C11 (or its whole tensor) equals plane-stress elasticity",
    )
    surface_correction: bool = Field(False, description="energy-method surface correction (Madenci & Oterkus)")
    grid: Literal["nodes", "cells"] | None = Field(
        None,
        description="'nodes' (the default): nodes at x0 + i dx, y0 + j dx, on the edges too; 'cells': at the centres "
        "of the dx cells (x0 + (i + 1/2) dx, ...), the fracture benchmarks' grid",
    )
    no_fail_edges: list[Edge] | None = Field(
        None, description="edges within delta of which no bond breaks (e.g. the loaded ones: ['top', 'bottom'])"
    )
    force_path: Literal["matrix", "bonds"] = Field(
        "matrix",
        description="'matrix': the sparse stiffness K u (linear, fastest); 'bonds': the bond-law force function "
        "a nonlinear law takes (gather, stretch, law, scatter; solvers/integrators/explicit_force.py), "
        "for the full PD plate and the Dirichlet PD subdomain",
    )


class PlateCoupling(_Strict):
    """FE on x <= x_I, PD on x > x_I (the straight interface x = x_I); the graded zone's shape."""

    x_interface: float = Field(description="interface x_I (m), snapped down to an FE column; inside the plate")
    zone_length: float = Field(
        0.03, ge=0, description="method zone: length (m) over which PD bonds fade into FE quads left of x_I (0: a step)"
    )
    zone_profile: Literal["cosine", "linear"] = Field("cosine", description="method zone: shape of the fade")
    x_interface_right: float | None = Field(
        None,
        description="fracture cases, method schwarz: the right interface x (m) of a PD band with FE on both sides "
        "(the graded fracture junction mirrored at x_b; docs/adaptive.md); none: PD to the plate's right edge",
    )


class PlateSchwarz(SchwarzBase):
    """Partitioned coupling of the plate by two solver processes.

    ``junction = "graded"`` (the default): the graded zone of method ``zone`` split between the
    two solvers, which exchange their partial internal forces on the shared column once per step
    (stable, conserves the discrete energy; docs/plate.md). ``"dirichlet"``: the paper's
    Schwarz alternating method with Dirichlet bands along x = x_I (gamma1, gamma2 as for the bar);
    in 2D its converged operator has complex eigenvalue pairs (a slow growth, SPEC "2D").
    """

    key_order = (
        "junction",
        "config_case",
        "gamma1",
        "gamma2",
        "eps",
        "convergence",
        "max_iterations",
        "relaxation",
        "omega",
        "variant",
        "fe_substeps",
        "overlap",
        "damage_margin",
        "adaptive",
        "adapt_every",
        "adapt_threshold",
        "adapt_margin",
    )

    junction: Literal["graded", "dirichlet"] = Field(
        "graded", description="'graded': force exchange across the graded zone; 'dirichlet': Schwarz Dirichlet bands"
    )
    fe_substeps: Literal[1] = Field(1, description="FE subcycling is not offered for plates")
    overlap: Literal[0.0] = Field(0.0, description="no extra overlap for plates")
    damage_margin: float | None = Field(
        None,
        ge=0,
        description="fracture: a run stops (status damage_at_interface) when damage the load made comes within this "
        "distance (m) of the coupling zone, whose FE side cannot break (default 2 delta)",
    )
    adaptive: bool | None = Field(
        None,
        description="fracture with coupling.x_interface_right: the PD band's right interface moves right ahead of the "
        "damage at run time (FE hands its elements to PD; docs/adaptive.md)",
    )
    adapt_every: float | None = Field(
        None, gt=0, description="adaptive: the damage is checked every this many seconds (default 0.25 us)"
    )
    adapt_threshold: float | None = Field(
        None,
        gt=0,
        description="adaptive: a move when new damage comes within this distance (m) of the right interface "
        "(default 6 delta)",
    )
    adapt_margin: float | None = Field(
        None,
        gt=0,
        description="adaptive: a move puts the right interface this far (m) right of the damage front, rounded up to "
        "whole FE elements (default 16 delta)",
    )


class PlateMetrics(MetricsCfg):
    """Where the plate metrics are evaluated."""

    late_window: list[float] | None = Field(
        None,
        min_length=2,
        max_length=2,
        description="R_late: the largest R over the snapshots in this window [t_lo, t_hi] (s); time.snapshot_times "
        "must sample it at most 1e-5 s apart (SPEC '2D': [4.9e-4, 7.9e-4] for plate_wave)",
    )

    edge_exclusion: float = Field(
        0.0, ge=0, description="leave out of R the PD nodes within this distance (m) of the edges y = 0 and y = Ly"
    )
    crack_sample_every: float | None = Field(
        None,
        gt=0,
        description="fracture: the damage is sampled every this many seconds for the crack tip (default 0.5 us)",
    )
    crack_threshold: float | None = Field(
        None, gt=0, lt=1, description="fracture: damage above which a node belongs to the crack (default 0.35, SPEC)"
    )
    branch_behind: float | None = Field(
        None,
        gt=0,
        description="fracture: branches are counted on the vertical line this far (m) behind the tip (default 2 mm)",
    )


class PlateArlequin(ArlequinCfg):
    """Penalty Arlequin coupling of the plate (docs/arlequin.md section "Plates"): an overlap band of
    ``overlap_elements`` FE columns about x_I where FE and PD energies are blended by alpha(x)."""


class PlateSplice(_Strict):
    """Splice coupling of the plate (docs/splice.md section "Plates"): PD nodes bond to virtual lattice points in
    the FE part, whose displacement the FE shape functions interpolate."""

    variant: Literal["nonsymmetric", "symmetric"] = Field(
        "nonsymmetric",
        description="FE rows without the PD bonds' reactions and with the coupled strip (the paper's form), or "
        "with the reactions and without the strip (symmetric, energy-conserving, ghost forces)",
    )


class PlateCase(CaseBase):
    """One plate benchmark (SPEC "2D")."""

    dim: Literal[2] = Field(description="2: a plate (the bar cases have no dim, or 1)")
    key_order = (
        "dim",
        "name",
        "description",
        "material",
        "geometry",
        "loading",
        "fe",
        "pd",
        "time",
        "coupling",
        "metrics",
        "schwarz",
        "arlequin",
        "splice",
        "cracks",
    )

    material: PlateMaterial
    geometry: PlateGeometry
    loading: PlateLoading = Field(default_factory=PlateLoading)
    fe: PlateFE
    pd: PlatePD
    coupling: PlateCoupling
    metrics: PlateMetrics = Field(default_factory=PlateMetrics)
    schwarz: PlateSchwarz = Field(default_factory=PlateSchwarz)
    arlequin: PlateArlequin | None = Field(None, description="method arlequin: the overlap band (defaults if absent)")
    splice: PlateSplice | None = Field(None, description="method splice: the variant (defaults if absent)")
    cracks: list[CrackSegment] | None = Field(None, description="pre-existing cracks ([[cracks]], needs material.G0)")

    @property
    def arlequin_cfg(self) -> PlateArlequin:
        """The ``arlequin`` section, or its defaults when the case has none."""
        return self.arlequin if self.arlequin is not None else PlateArlequin()

    @property
    def splice_cfg(self) -> PlateSplice:
        """The ``splice`` section, or its defaults when the case has none."""
        return self.splice if self.splice is not None else PlateSplice()

    @property
    def fracture(self) -> bool:
        """True when the PD bonds break (``material.G0`` given): the PMB law, damage and crack metrics."""
        return self.material.G0 is not None

    @model_validator(mode="after")
    def _consistent(self) -> PlateCase:
        g = self.geometry
        if not g.x0 < self.coupling.x_interface < g.x0 + g.Lx:
            raise ValueError(
                f"coupling.x_interface = {self.coupling.x_interface} m must lie inside the plate "
                f"({g.x0}, x0 + Lx = {g.x0 + g.Lx}) m"
            )
        self._check_fracture_options()
        for sec in ("fe", "pd"):
            dx = getattr(self, sec).dx
            for axis, length in (("Lx", g.Lx), ("Ly", g.Ly)):
                n = length / dx
                if n < 2 or abs(n - round(n)) > 1e-6 * n:
                    raise ValueError(
                        f"{sec}.dx = {dx} m must divide geometry.{axis} = {length} m into at least 2 whole cells"
                    )
        if round(self.fe.dx / self.pd.dx) < 1 or abs(self.fe.dx / self.pd.dx - round(self.fe.dx / self.pd.dx)) > 1e-6:
            raise ValueError(
                f"fe.dx = {self.fe.dx} m must be a whole multiple of pd.dx = {self.pd.dx} m "
                "(matching or non-matching grids)"
            )
        reach = (self.pd.horizon_factor + 0.5) * self.pd.dx
        if g.periodic_y and g.Ly < 2 * reach:
            raise ValueError(
                f"geometry.Ly = {g.Ly} m with geometry.periodic_y: the period must be at least 2 (delta + dx/2) = "
                f"{2 * reach:.6g} m, else a node's horizon reaches its own periodic images (bonds would be lost)"
            )
        self._check_late_window()
        if self.time.dt > self.time.t_end:
            raise ValueError(f"time.dt = {self.time.dt} s is larger than time.t_end = {self.time.t_end} s")
        check_run(*self.run_sizes(), 2, self.time.dt, self.time.t_end, len(self.time.snapshot_times))
        return self

    def run_sizes(self) -> tuple[float, float, float, float]:
        """(PD nodes, FE nodes, nonzeros per PD row, per FE row) of the whole plate (the budget's sizes)."""
        g = self.geometry
        pd_nodes = (g.Lx / self.pd.dx + 4) * (g.Ly / self.pd.dx + 1)
        fe_nodes = (g.Lx / self.fe.dx + 1) * (g.Ly / self.fe.dx + 1)
        row_nnz = 2 * (math.pi * (self.pd.horizon_factor + 0.5) ** 2 + 1)  # bonds within the horizon, 2 components
        return pd_nodes, fe_nodes, row_nnz, 18

    def _check_late_window(self) -> None:
        """metrics.late_window lies in the run and time.snapshot_times sample it at most 1e-5 s apart."""
        w = self.metrics.late_window
        if w is None:
            return
        lo, hi = w
        if not 0 <= lo < hi <= self.time.t_end + 0.5 * self.time.dt:
            raise ValueError(
                f"metrics.late_window = {w} s must satisfy 0 <= t_lo < t_hi <= time.t_end = {self.time.t_end} s"
            )
        ts = sorted(t for t in self.time.snapshot_times if lo - 0.5 * self.time.dt <= t <= hi + 0.5 * self.time.dt)
        gaps = [b - a for a, b in zip([lo, *ts], [*ts, hi], strict=True)]
        if not ts or max(gaps) > LATE_SPACING * (1 + 1e-9):
            raise ValueError(
                f"metrics.late_window = {w} s needs time.snapshot_times at most {LATE_SPACING:g} s apart over it "
                f"(largest gap {max(gaps):.3g} s); e.g. every 1e-5 s from {lo} to {hi} s"
            )

    def _check_fracture_options(self) -> None:
        """The fracture cases' options need the PMB plate (``material.G0``) and a plate without periodic images."""
        g, pd = self.geometry, self.pd
        needs_g0 = {
            "cracks": self.cracks,
            "pd.no_fail_edges": pd.no_fail_edges,
            "geometry.origin": g.origin,
            "geometry.fixed_edge": g.fixed_edge,
            "pd.grid": pd.grid,
            "loading.tractions": self.loading.tractions,
            "schwarz.damage_margin": self.schwarz.damage_margin,
            "metrics.crack_sample_every": self.metrics.crack_sample_every,
            "metrics.crack_threshold": self.metrics.crack_threshold,
            "metrics.branch_behind": self.metrics.branch_behind,
        }
        if not self.fracture:
            given = [k for k, v in needs_g0.items() if v is not None]
            if given:
                raise ValueError(
                    f"{', '.join(given)} belong to the fracture cases: give material.G0 (J/m^2) too, or leave them out "
                    "(the linearised elastic plate has its edge x = 0 fixed, nodes on a grid from (0, 0), no cracks)"
                )
            return
        if g.periodic_y:
            raise ValueError("geometry.periodic_y with material.G0: the breaking PD plate has no periodic images")
        if pd.calibration != "none" or pd.surface_correction or pd.micromodulus != "standard":
            raise ValueError(
                "material.G0 takes the standard micromodulus without calibration or surface correction "
                f"(pd.micromodulus = {pd.micromodulus!r}, pd.calibration = {pd.calibration!r}, "
                f"pd.surface_correction = {pd.surface_correction}): the PMB law of docs/fracture.md"
            )
        for k, c in enumerate(self.cracks or []):
            for px, py, end in ((c.x0, c.y0, "0"), (c.x1, c.y1, "1")):
                if not (g.x0 - 1e-12 <= px <= g.x0 + g.Lx + 1e-12 and g.y0 - 1e-12 <= py <= g.y0 + g.Ly + 1e-12):
                    raise ValueError(
                        f"cracks[{k}] end ({px}, {py}) (x{end}, y{end}) lies outside the plate "
                        f"[{g.x0}, {g.x0 + g.Lx}] x [{g.y0}, {g.y0 + g.Ly}] m"
                    )
