"""Dispersion relations of the bar models and waves built from them.

* Continuous bond-based PD with constant micromodulus (paper eq. 27, SPEC):
  v / c0 = 2 sqrt(Cin(k delta)) / (k delta),  Cin(x) = int_0^x (1 - cos t) / t dt.
* Discrete PD (uniform grid, partial volumes): omega^2 = 4E/(rho delta^2) sum_m beta_m/m (1 - cos(k m dx)).
* Lumped-mass linear FE: omega^2 = 4E/(rho dx^2) sin^2(k dx / 2).
* Central differences in time map a spatial frequency Omega to the simulated one
  omega = (2/dt) arcsin(Omega dt / 2).

Units: k in 1/m, omega in rad/s, velocities in m/s.
"""

from __future__ import annotations

import numpy as np
from scipy.special import sici

EULER_GAMMA = 0.5772156649015329


def cin(x: np.ndarray) -> np.ndarray:
    """Cin(x) = int_0^x (1 - cos t)/t dt = gamma + ln x - Ci(x); series for small x."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < 1e-2
    xs = np.where(small, 1.0, x)
    big = EULER_GAMMA + np.log(np.abs(xs)) - sici(np.abs(xs))[1]
    x2 = x * x
    series = x2 / 4 - x2 * x2 / 96 + x2**3 / 4320
    return np.where(small, series, big)


def pd_phase_velocity_continuous(k: np.ndarray, delta: float) -> np.ndarray:
    """Paper eq. 27: v / c0 of continuous 1D bond-based PD with constant micromodulus."""
    kd = np.asarray(k, dtype=float) * delta
    kd = np.where(kd == 0, 1e-30, kd)
    return 2.0 * np.sqrt(cin(kd)) / kd


def pd_bond_weights(dx: float, delta: float, partial_volumes: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour offsets m (in cells) and factors beta_m of the uniform PD grid (SPEC rule)."""
    m = np.arange(1, int(np.floor((delta + 0.5 * dx) / dx * (1 + 1e-12))) + 1)
    if partial_volumes:
        beta = np.clip((delta + 0.5 * dx - m * dx) / dx, 0.0, 1.0)
    else:
        beta = (m * dx <= delta * (1 + 1e-12)).astype(float)
    keep = beta > 0
    return m[keep], beta[keep]


def pd_omega_discrete(k: np.ndarray, dx: float, delta: float, E: float, rho: float, partial_volumes: bool = True) -> np.ndarray:
    """Spatial angular frequency (rad/s) of the discrete PD bar for wavenumbers k (1/m)."""
    m, beta = pd_bond_weights(dx, delta, partial_volumes)
    k = np.asarray(k, dtype=float)[..., None]
    w2 = 4.0 * E / (rho * delta * delta) * np.sum(beta / m * (1.0 - np.cos(k * m * dx)), axis=-1)
    return np.sqrt(np.maximum(w2, 0.0))


def fe_omega_discrete(k: np.ndarray, dx: float, E: float, rho: float) -> np.ndarray:
    """Spatial angular frequency (rad/s) of the lumped-mass linear FE bar."""
    return 2.0 * np.sqrt(E / rho) / dx * np.abs(np.sin(0.5 * np.asarray(k, dtype=float) * dx))


def central_difference_omega(omega_space: np.ndarray, dt: float) -> np.ndarray:
    """Frequency (rad/s) actually simulated by central differences for a spatial frequency Omega."""
    return 2.0 / dt * np.arcsin(np.clip(0.5 * dt * np.asarray(omega_space, dtype=float), -1.0, 1.0))


def wavenumber_of(omega_time: np.ndarray, omega_space_of_k, k_max: float, dt: float, n_table: int = 20001) -> np.ndarray:
    """Wavenumber (1/m) on the first rising branch with simulated frequency ``omega_time``.

    Frequencies above the branch maximum do not propagate (evanescent): NaN is returned.
    """
    k = np.linspace(0.0, k_max, n_table)
    w = central_difference_omega(omega_space_of_k(k), dt)
    rising = np.flatnonzero(np.diff(w) <= 0)
    top = rising[0] + 1 if rising.size else k.size
    k, w = k[:top], w[:top]
    om = np.asarray(omega_time, dtype=float)
    out = np.interp(om, w, k)
    return np.where(om <= w[-1], out, np.nan)


def boundary_driven_wave(
    x: np.ndarray,
    t: float,
    drive,
    L: float,
    dt: float,
    omega_space_of_k,
    k_max: float,
    t_taper: float | None = None,
) -> np.ndarray:
    """Displacement (m) at nodes ``x`` and time ``t`` of a semi-infinite discrete bar driven at x = L.

    The drive history g(t_n) (zero before t = 0) is decomposed into discrete-time harmonics
    (FFT over a padded window); each travels to the left as exp(i(omega t + k(omega)(x - L)))
    with k(omega) from the model's discrete dispersion relation including central-difference
    time stepping. Exact for a uniform lumped chain whose driven node is its last node, up to
    the window's periodic wrap-around (kept negligible by padding and a smooth taper after t).
    Valid only before any reflection reaches x.
    """
    n_t = int(round(t / dt))
    taper = n_t if t_taper is None else int(round(t_taper / dt))
    xs = np.asarray(x, dtype=float)
    # slowest signal that matters travels at >= 0.2 c0 (group velocity of the modes carrying energy);
    # the window must outlast drive + taper + the travel to the farthest node, with margin
    c_est = omega_space_of_k(np.array([1e-6 * k_max]))[0] / (1e-6 * k_max)
    delay = int(np.ceil((L - xs.min()) / (0.2 * c_est) / dt)) if xs.size else 0
    n_pad = int(2 ** np.ceil(np.log2(3 * (n_t + 2 * taper + delay + 2))))
    tn = np.arange(n_pad) * dt
    # the drive itself continues past t (no kink at t, where it would leak non-causal high
    # frequencies), then a raised-cosine window takes it smoothly to zero
    n_on = n_t + 1 + taper // 2
    window = np.zeros(n_pad)
    window[:n_on] = 1.0
    window[n_on : n_on + taper] = 0.5 * (1 + np.cos(np.linspace(0, np.pi, taper + 2)[1:-1]))
    live = np.flatnonzero(window)
    sig = np.zeros(n_pad)
    sig[live] = np.asarray([drive(tn[i]) for i in live]) * window[live]
    spec = np.fft.rfft(sig)
    omega = 2 * np.pi * np.fft.rfftfreq(n_pad, dt)
    k = wavenumber_of(omega, omega_space_of_k, k_max, dt)
    spec = np.where(np.isnan(k), 0.0, spec)
    k = np.nan_to_num(k)
    phase = np.exp(1j * np.outer(xs - L, k)) * np.exp(1j * omega * n_t * dt)[None, :]
    weights = np.full(omega.size, 2.0)
    weights[0] = 1.0
    if n_pad % 2 == 0:
        weights[-1] = 1.0
    return (phase @ (weights * spec)).real / n_pad
