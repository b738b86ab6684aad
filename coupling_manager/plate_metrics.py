"""SPEC "2D" metrics of a plate run (displacements in m, Euclidean norm of the 2-vector).

* R: max over PD nodes with x > x_I + delta (and farther than ``metrics.edge_exclusion`` from the
  edges y = 0, Ly) of |u_c - u_PD,ref| at the reflection time, the reference being full PD on the
  same grid; also relative to the incident amplitude (the drive's A, or the largest |u| the PD
  reference records at the interface point (x_I, y_c)).
* R_late (``metrics.late_window``): the largest R over every snapshot in the window, and the time of it
  (SPEC "2D" revised: a junction reaching far into FE reflects from there after the reflection time).
  For Arlequin R's region also leaves out an overlap that reaches beyond x_I + delta.
* T: the same over FE nodes with x < x_I - delta against the full-FE reference, with the
  difference of the two references themselves on the same nodes (most of T is the models'
  difference, not the coupling's).
* energy: the run's total energy (J) at its end against the PD reference's.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from pdfe.coupling_manager.snapshots import snapshot_at
from pdfe.solvers.matching import match_nodes


def max_difference(
    x: np.ndarray, u: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray, where: np.ndarray, tol: float
) -> float:
    """max |u - u_ref| (m) over the nodes of x selected by ``where`` that the reference also has."""
    ia, ib = match_nodes(x[where], x_ref, tol)
    if ia.size == 0:
        return math.nan
    return float(np.max(np.linalg.norm(u[where][ia] - u_ref[ib], axis=1)))


def incident_amplitude(case, pd_ref: dict) -> float:
    """The incident wave's amplitude (m): the drive's A, or max |u| of the PD reference at (x_I, y_c)."""
    if case.loading.drive is not None:
        return abs(case.loading.drive.amplitude)
    p = np.asarray(pd_ref.get("probes_pd", np.zeros((0, 0))))
    if p.shape[1] < 4:
        return math.nan
    return float(np.max(np.hypot(p[:, 2], p[:, 3])))


def plate_metrics(
    case, method: str, res: dict, zone: tuple[float, float] | None, reference: Callable[..., dict]
) -> dict:
    """R, T, the references' own difference and the energy balance of a plate run (see the module
    docstring); ``reference(case, model)`` gives the full-PD and full-FE references' result arrays."""
    out: dict = {}
    coupled = method not in ("fe", "pd")
    t_r = case.metrics.reflection_time or case.time.t_end
    snaps = np.asarray(res.get("snapshot_t", []))
    e = np.asarray(res.get("energy", []))
    if e.size:
        out["energy_final"] = float(e[-1])
        out["energy_max"] = float(e.max())
    if case.fracture:  # the crack's metrics come from the damage samples; a coupled run is compared with full PD
        if zone is not None and coupled:
            out["coupling_zone"] = [float(zone[0]), float(zone[1])]
        return out | (fracture_comparison(case, res, reference) if coupled else {})
    if not coupled or snaps.size == 0 or np.min(np.abs(snaps - t_r)) > case.time.dt:
        return out
    xi, delta, tol = case.coupling.x_interface, case.delta, 1e-3 * case.pd.dx
    ex, Ly = case.metrics.edge_exclusion, case.geometry.Ly
    pd_ref = reference(case, "pd")
    if "x_pd" in res:
        x, u = snapshot_at(res, "pd", t_r)
        xr, ur = snapshot_at(pd_ref, "pd", t_r)
        # Arlequin's PD nodes in the overlap carry a blended model: its R starts beyond the overlap too
        x_beyond = max(xi + delta, zone[1] if (zone is not None and method == "arlequin") else -math.inf)
        where = (x[:, 0] > x_beyond + tol) & (x[:, 1] >= ex - tol) & (x[:, 1] <= Ly - ex + tol)
        out["reflected_amplitude_R"] = max_difference(x, u, xr, ur, where, tol)
        if case.metrics.late_window is not None:
            out.update(late_reflection(case, res, pd_ref, where, tol))
        amp = incident_amplitude(case, pd_ref)
        out["incident_amplitude"] = amp
        out["reflected_amplitude_R_relative"] = out["reflected_amplitude_R"] / amp if amp else math.nan
        if pd_ref["energy"].size:
            out["energy_final_pd_reference"] = float(pd_ref["energy"][-1])
            if e.size:
                out["energy_final_relative_to_pd_reference"] = float(e[-1] / pd_ref["energy"][-1] - 1.0)
    if "x_fe" in res:
        fe_ref = reference(case, "fe")
        x, u = snapshot_at(res, "fe", t_r)
        xr, ur = snapshot_at(fe_ref, "fe", t_r)
        where = x[:, 0] < xi - delta - tol
        out["transmitted_error"] = max_difference(x, u, xr, ur, where, tol)
        xp, up = snapshot_at(pd_ref, "pd", t_r)
        out["references_difference"] = max_difference(xr, ur, xp, up, xr[:, 0] < xi - delta - tol, tol)
    out["metric_time"] = float(t_r)
    if zone is not None:
        out["coupling_zone"] = [float(zone[0]), float(zone[1])]
    return out


def late_reflection(case, res: dict, pd_ref: dict, where: np.ndarray, tol: float) -> dict:
    """R_late (m): the largest R over the snapshots of ``metrics.late_window`` that the PD reference also
    has, and its time (s) (the PD nodes ``where``, as for R); empty when there is none."""
    lo, hi = case.metrics.late_window
    half = 0.5 * case.time.dt
    ts = np.asarray(res["snapshot_t"])
    tr = np.asarray(pd_ref["snapshot_t"])
    x = np.asarray(res["x_pd"])
    best, t_best, n = -math.inf, math.nan, 0
    for k in np.flatnonzero((ts >= lo - half) & (ts <= hi + half)):
        j = int(np.argmin(np.abs(tr - ts[k])))
        if abs(tr[j] - ts[k]) > half:
            continue
        r = max_difference(
            x, np.asarray(res["snap_pd"])[k], np.asarray(pd_ref["x_pd"]), pd_ref["snap_pd"][j], where, tol
        )
        n += 1
        if r > best:
            best, t_best = r, float(ts[k])
    if n == 0:
        return {}
    return {"reflected_amplitude_R_late": float(best), "reflected_amplitude_R_late_time": t_best}


def fracture_comparison(case, res: dict, reference: Callable[..., dict]) -> dict:
    """A coupled fracture run against full PD on the same PD grid (SPEC "Fracture"): the largest
    difference of the crack tip x over the samples both have (m), and at the last damage snapshot, over the
    PD nodes beyond the coupling zone (x > x_I + delta), the cracked nodes (phi > the crack threshold) of
    both: the share of them cracked in one run but not the other (node by node), the share farther than
    delta from every cracked node of the other run, and the largest such distance (m: the two cracks'
    Hausdorff distance)."""
    from scipy.spatial import cKDTree

    ref = reference(case, "pd")
    out: dict = {}
    t, tip = np.asarray(res.get("crack_tip_t", [])), np.asarray(res.get("crack_tip_x", []))
    tr, tipr = np.asarray(ref.get("crack_tip_t", [])), np.asarray(ref.get("crack_tip_x", []))
    if t.size and tr.size:
        common, ia, ib = np.intersect1d(np.round(t / case.time.dt), np.round(tr / case.time.dt), return_indices=True)
        d = np.abs(tip[ia] - tipr[ib])
        both = np.isfinite(d)
        out["crack_tip_difference_max"] = float(np.max(d[both])) if np.any(both) else math.nan
        out["crack_tip_x_final_pd_reference"] = float(np.nanmax(tipr)) if np.any(np.isfinite(tipr)) else math.nan
    if "damage_pd" in res and "damage_pd" in ref and len(res["damage_pd"]) and len(ref["damage_pd"]):
        thr = case.metrics.crack_threshold if case.metrics.crack_threshold is not None else 0.35
        x_res = np.asarray(res["x_pd"])
        beyond = np.flatnonzero(x_res[:, 0] > case.coupling.x_interface + case.delta)
        ia, ib = match_nodes(x_res[beyond], ref["x_pd"], 1e-3 * case.pd.dx)
        a, b = res["damage_pd"][-1][beyond][ia] > thr, ref["damage_pd"][-1][ib] > thr
        either = np.count_nonzero(a | b)
        out["cracked_nodes"] = float(np.count_nonzero(a))
        out["cracked_nodes_pd_reference"] = float(np.count_nonzero(b))
        out["cracked_nodes_differing_share"] = float(np.count_nonzero(a ^ b)) / either if either else 0.0
        xa, xb = x_res[beyond][ia][a], x_res[beyond][ia][b]
        if xa.size and xb.size:
            da, db = cKDTree(xb).query(xa)[0], cKDTree(xa).query(xb)[0]
            apart = np.count_nonzero(da > case.delta * (1 + 1e-9)) + np.count_nonzero(db > case.delta * (1 + 1e-9))
            out["cracked_nodes_apart_share"] = float(apart) / (xa.shape[0] + xb.shape[0])
            out["crack_set_distance_max"] = float(max(da.max(), db.max()))
    return out
