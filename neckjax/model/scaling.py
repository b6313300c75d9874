"""Body-size scaling of a neck parameter set: one nominal set to occupants of other statures and
masses.

Dimensional analysis with independent length and mass ratios, after Mertz H.J. (1984), "A procedure
for normalizing impact response data", SAE 840884, and Eppinger R.H. et al. (1984), SAE 840885,
with equal elastic modulus:

    λ_L = H / H_ref,  λ_m = M / M_ref
    link lengths ∝ λ_L;  segment and head masses ∝ λ_m;  inertias ∝ λ_m λ_L²
    moments (Camacho A) ∝ λ_L³;  exponent B, angles, limits unchanged
    rotational damping ∝ √(k I) ∝ λ_L^2.5 λ_m^0.5  (time scale √(I/k) kept consistent)
    axial stiffness ∝ λ_L;  axial damping ∝ √(λ_L λ_m)

H [m] is the stature and M [kg] the body mass; ``H_ref``, ``M_ref`` are the size the nominal set
represents (the thesis model is a 50th percentile male: 1.75 m, 78 kg, the Hybrid III 50th male
nominal). Per-joint stiffness factors (on Camacho A) and damping factors (on the rotational and
axial dampings) are applied after scaling. The active-muscle parameters are not scaled.
"""

from __future__ import annotations

import numpy as np

from neckjax.model import muscles
from neckjax.model.params import NeckParams

#: fields scaled by the law above; every other geometric/passive field is copied per member
_SCALED = ("length", "theta0", "mass", "inertia", "A_flex", "B_flex", "A_ext", "B_ext", "c_rot",
           "k_axial", "c_axial", "lim_flex", "lim_ext", "k_lim", "delta_lim", "c_lim")  # fmt: skip


def scale_params(nominal: NeckParams, stature, mass, stiffness_factor, damping_factor, *,
                 reference_stature: float, reference_mass: float) -> NeckParams:  # fmt: skip
    """A batched :class:`NeckParams` of n occupants scaled from ``nominal`` by the law above.

    ``stature`` [m] and ``mass`` [kg]: shape (n,); ``stiffness_factor`` and ``damping_factor``
    [-]: shape (n, 8), per joint (1 = nominal); ``reference_stature`` [m] and ``reference_mass``
    [kg]: the size ``nominal`` represents. Every field of the result has a leading axis n."""
    lam_l = (np.asarray(stature, float) / reference_stature)[:, None]
    lam_m = (np.asarray(mass, float) / reference_mass)[:, None]
    kf, cf = np.asarray(stiffness_factor, float), np.asarray(damping_factor, float)
    nom = {f: np.asarray(getattr(nominal, f), float) for f in _SCALED}
    n = lam_l.shape[0]
    tile = lambda a: np.broadcast_to(a, (n,) + np.shape(a)).copy()  # noqa: E731
    return NeckParams(
        length=nom["length"] * lam_l,
        theta0=tile(nom["theta0"]),
        mass=nom["mass"] * lam_m,
        inertia=nom["inertia"] * lam_m * lam_l**2,
        A_flex=nom["A_flex"] * lam_l**3 * kf,
        B_flex=tile(nom["B_flex"]),
        A_ext=nom["A_ext"] * lam_l**3 * kf,
        B_ext=tile(nom["B_ext"]),
        c_rot=nom["c_rot"] * lam_l**2.5 * np.sqrt(lam_m) * cf,
        k_axial=nom["k_axial"] * lam_l,
        c_axial=nom["c_axial"] * np.sqrt(lam_l * lam_m) * cf,
        lim_flex=tile(nom["lim_flex"]),
        lim_ext=tile(nom["lim_ext"]),
        k_lim=tile(nom["k_lim"]),
        delta_lim=tile(nom["delta_lim"]),
        c_lim=tile(nom["c_lim"]),
        **{f: tile(np.asarray(getattr(nominal, f), float)) for f in muscles.FIELDS},  # unscaled
        plane=nominal.plane,
    )
