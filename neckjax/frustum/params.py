"""Design parameters and model options of the foam-filled conical frustum crush model.

SI units throughout: m, rad, Pa, kg/m³, N. The thesis works in mm, MPa and degrees; conversions
happen only at I/O (TOML files and the CLI take mm / MPa / degrees, see
:func:`FrustumDesign.from_engineering`).

Reference: F. Yang, M. Wang, M.T.Z. Hassan, S.A. Meguid, A.M.S. Hamouda, *Effect of interfacial
friction and fold penetration on the progressive collapse of foam-filled frustum using kinematically
admissible model*, Int. J. Crashworthiness 23 (2018) 581-592, doi:10.1080/13588265.2017.1359462;
reproduced as chapter 7 of the thesis (``shared/seed/000_97763b5cde05825a.txt``). Every expression
is taken from the working specification ``docs/frustum.md``.
"""

from __future__ import annotations

import math
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["FrustumDesign", "CrushOptions", "table_7_1", "DESIGN_FIELDS", "ENGINEERING_UNITS"]

#: Numeric fields of :class:`FrustumDesign`, in order, with their SI unit.
DESIGN_FIELDS: dict[str, str] = {
    "t0": "m",
    "alpha": "rad",
    "R_top": "m",
    "L": "m",
    "sigma_y": "Pa",
    "sigma_foam": "Pa",
    "c_f": "-",
    "r": "-",
    "rho_shell": "kg/m^3",
    "rho_foam": "kg/m^3",
}

#: Unit used for each field in TOML design files and on the command line, and its factor to SI.
ENGINEERING_UNITS: dict[str, tuple[str, float]] = {
    "t0": ("mm", 1e-3),
    "alpha": ("deg", math.pi / 180.0),
    "R_top": ("mm", 1e-3),
    "L": ("mm", 1e-3),
    "sigma_y": ("MPa", 1e6),
    "sigma_foam": ("MPa", 1e6),
    "c_f": ("-", 1.0),
    "r": ("-", 1.0),
    "rho_shell": ("kg/m^3", 1.0),
    "rho_foam": ("kg/m^3", 1.0),
}

_ALPHA_MAX = math.radians(30.0)


def _as_float(x) -> jax.Array:
    """Converter of the numeric fields: a floating array (ints would change dtype and recompile)."""
    return jnp.asarray(x, dtype=float)


def _as_float(x) -> jax.Array:
    """Converter of the numeric fields: a floating array (ints would change dtype and recompile)."""
    return jnp.asarray(x, dtype=float)


def _concrete(x) -> np.ndarray | None:
    """The value of ``x`` as a NumPy array, or ``None`` while it is being traced."""
    if isinstance(x, jax.core.Tracer):
        return None
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


class FrustumDesign(eqx.Module):
    """One foam-filled (or empty) conical frustum absorber, crushed at its small end.

    Every numeric field is an array leaf, so new values never recompile and a batch of designs is
    the same Module with leaves of shape ``(n,)`` (make it with :func:`jax.vmap` or by passing
    arrays).

    Attributes:
        t0: wall thickness, constant along the generator [m].
        alpha: semi-apical (taper) angle, ``0 <= alpha < 30°`` [rad]. ``alpha = 0`` is a cylinder.
        R_top: mid-surface radius of the small (crushed) end [m].
        L: axial length of the frustum [m].
        sigma_y: tensile characteristic flow stress of the shell,
            ``sigma_c = (sigma_0.2 + sigma_u)/2`` (Hanssen) [Pa].
        sigma_foam: plateau stress of the foam core, also the shell-foam contact pressure ``p``;
            ``0`` gives the empty frustum [Pa].
        c_f: Coulomb friction coefficient between shell and foam [-].
        r: ratio of compressive to tensile flow stress of the shell (docs/frustum.md §12: 1) [-].
        rho_shell: density of the shell material (Table 7.2: 2700) [kg/m³].
        rho_foam: density of the foam core (Table 7.2: 270) [kg/m³].

    Raises:
        ValueError: at construction with concrete values, for non-physical input: ``t0 >= R_top``,
            ``alpha`` outside ``[0°, 30°)``, non-positive ``t0``, ``R_top``, ``L``, ``sigma_y`` or
            ``r``, negative ``sigma_foam``, ``c_f`` or densities, or non-finite values.
    """

    t0: jax.Array = eqx.field(converter=_as_float)
    alpha: jax.Array = eqx.field(converter=_as_float)
    R_top: jax.Array = eqx.field(converter=_as_float)
    L: jax.Array = eqx.field(converter=_as_float)
    sigma_y: jax.Array = eqx.field(converter=_as_float)
    sigma_foam: jax.Array = eqx.field(converter=_as_float)
    c_f: jax.Array = eqx.field(converter=_as_float, default=0.0)
    r: jax.Array = eqx.field(converter=_as_float, default=1.0)
    rho_shell: jax.Array = eqx.field(converter=_as_float, default=2700.0)
    rho_foam: jax.Array = eqx.field(converter=_as_float, default=270.0)

    def __check_init__(self):
        self.validate()

    def validate(self) -> FrustumDesign:
        """Raise ``ValueError`` naming the field and its unit if a concrete value is non-physical.

        Traced values (inside ``jit``/``vmap``) are skipped: structure is checked at the boundary,
        where designs are built from user input.
        """
        vals = {name: _concrete(getattr(self, name)) for name in DESIGN_FIELDS}
        if any(v is None for v in vals.values()):
            return self
        for name, v in vals.items():
            unit = DESIGN_FIELDS[name]
            if not np.all(np.isfinite(v)):
                raise ValueError(f"FrustumDesign.{name} must be finite [{unit}], got {v}")
        positive = ("t0", "R_top", "L", "sigma_y", "r")
        nonneg = ("sigma_foam", "c_f", "rho_shell", "rho_foam")
        for name in positive:
            v = vals[name]
            if np.any(v <= 0):
                raise ValueError(
                    f"FrustumDesign.{name} must be > 0 [{DESIGN_FIELDS[name]}], got {_fmt(v)}"
                )
        for name in nonneg:
            v = vals[name]
            if np.any(v < 0):
                raise ValueError(
                    f"FrustumDesign.{name} must be >= 0 [{DESIGN_FIELDS[name]}], got {_fmt(v)}"
                )
        a = vals["alpha"]
        if np.any(a < 0) or np.any(a >= _ALPHA_MAX):
            raise ValueError(
                "FrustumDesign.alpha must lie in [0, 30°) i.e. [0, 0.5236) [rad], "
                f"got {_fmt(a)} rad = {_fmt(np.degrees(a))}°"
            )
        if np.any(vals["t0"] >= vals["R_top"]):
            raise ValueError(
                "FrustumDesign.t0 must be smaller than R_top (thin wall) [m], got "
                f"t0 = {_fmt(vals['t0'])} m >= R_top = {_fmt(vals['R_top'])} m"
            )
        return self

    @property
    def is_empty(self) -> jax.Array:
        return self.sigma_foam <= 0.0

    def empty(self) -> FrustumDesign:
        """The same shell without foam core (``sigma_foam = c_f = rho_foam = 0``)."""
        z = jnp.zeros_like(self.sigma_foam)
        return FrustumDesign(
            self.t0, self.alpha, self.R_top, self.L, self.sigma_y, z, z * 0, self.r, self.rho_shell, z
        )

    def replace(self, **changes) -> FrustumDesign:
        """A copy with fields replaced (SI values); the copy is validated."""
        unknown = set(changes) - set(DESIGN_FIELDS)
        if unknown:
            raise ValueError(f"unknown FrustumDesign field(s): {sorted(unknown)}")
        kw = {n: changes.get(n, getattr(self, n)) for n in DESIGN_FIELDS}
        return FrustumDesign(**kw)

    @classmethod
    def from_engineering(cls, **values) -> FrustumDesign:
        """Build from engineering units: mm, degrees, MPa (see :data:`ENGINEERING_UNITS`)."""
        unknown = set(values) - set(ENGINEERING_UNITS)
        if unknown:
            raise ValueError(f"unknown FrustumDesign field(s): {sorted(unknown)}")
        return cls(**{k: float(v) * ENGINEERING_UNITS[k][1] for k, v in values.items()})

    def to_engineering(self) -> dict[str, float]:
        """Concrete field values in the engineering units of :data:`ENGINEERING_UNITS`."""
        return {k: float(np.asarray(getattr(self, k))) / f for k, (_, f) in ENGINEERING_UNITS.items()}


def _fmt(v: np.ndarray) -> str:
    v = np.asarray(v)
    return f"{float(v):.6g}" if v.ndim == 0 else np.array2string(v, precision=6)


def table_7_1(**overrides) -> FrustumDesign:
    """The thesis' test sample (Tables 7.1-7.2): α = 3°, R_top = 45 mm, L = 130 mm, t0 = 1.8 mm,
    AL6061-T6 shell with σ_c = 125 MPa (2700 kg/m³), 10 % closed-cell Al foam with σ_f = 4 MPa
    (270 kg/m³), no friction. ``overrides`` are SI values of :class:`FrustumDesign` fields."""
    base = dict(
        t0=1.8e-3,
        alpha=math.radians(3.0),
        R_top=45e-3,
        L=130e-3,
        sigma_y=125e6,
        sigma_foam=4e6,
        c_f=0.0,
        r=1.0,
        rho_shell=2700.0,
        rho_foam=270.0,
    )
    unknown = set(overrides) - set(base)
    if unknown:
        raise ValueError(f"unknown FrustumDesign field(s): {sorted(unknown)}")
    base.update(overrides)
    return FrustumDesign(**base)


class CrushOptions(eqx.Module):
    """Modelling choices ([A] assumptions of the spec) and numerical settings. All static.

    Attributes:
        hinge: fully plastic hinge moment per unit length ``M_p`` (docs/frustum.md §11.1, §12):
            ``"von_mises"`` (default) ``σ t²/(2√3)``; ``"tresca"`` ``σ t²/4``;
            ``"printed"`` ``π σ t²/(2√3)`` as eq 7.13 is printed (not physical).
        hinge_r: scale ``M_p`` by ``2r/(1+r)`` (consistent hinge for ``r != 1``); default off,
            the thesis uses ``σ_yt`` only.
        clip: penetration (and friction) only where the shell moves into the foam,
            ``n·du >= 0`` (docs/frustum.md §12, "positive work"); default ``False`` = signed work as
            printed.
        ab_sub: include limb 1's segment a-b in the interaction integrals of later folds, as
            eq 7.32 is printed (docs/frustum.md §12); default ``False`` (kinematically consistent).
        update_L: use the revised interaction lengths ``L1*, L2*`` (eqs 7.28-7.29); ``False``
            gives the previous model [24].
        include_foam_in_opt: include ``F_foam`` in the (m, h) cost (docs/frustum.md §12); default
            ``False`` as eqs 7.26-7.27.
        reoptimise: re-optimise (m, h) in every fold (docs/frustum.md §12, default) or keep the
            fold-1 optimum for all folds.
        last_fold: ``"full"`` (default, docs/frustum.md §6): every fold that starts within the
            stroke is formed completely; ``"drop"``: only folds that end within the stroke are
            listed.
        n_gauss: Gauss-Legendre nodes in θ1 for the interaction work (64-128 give ~1e-6).
        max_folds: folds computed (fixed for jit/vmap); unused ones are masked out.
        cap_force: cap the *instantaneous* force at the squash load
            ``2π R_b t0 r σ_y + σ_f π(R_b+R_f)²/4`` for curves and the peak force
            (docs/frustum.md §10); never applied to mean forces or energies.
        m_bounds: bounds of the folding parameter m in the minimisation [-].
        h_bounds: bounds of ``h2/h0`` in the minimisation [-].
        grid: (n_m, n_h) points of the coarse start grid (docs/frustum.md §5: m ∈ [0.05, 0.95],
            ``h2/h0`` ∈ [0.3, 4]).
        rtol, atol, max_steps: BFGS settings of :func:`optimistix.minimise`.
    """

    hinge: Literal["von_mises", "tresca", "printed"] = eqx.field(static=True, default="von_mises")
    hinge_r: bool = eqx.field(static=True, default=False)
    clip: bool = eqx.field(static=True, default=False)
    ab_sub: bool = eqx.field(static=True, default=False)
    update_L: bool = eqx.field(static=True, default=True)
    include_foam_in_opt: bool = eqx.field(static=True, default=False)
    reoptimise: bool = eqx.field(static=True, default=True)
    last_fold: Literal["full", "drop"] = eqx.field(static=True, default="full")
    n_gauss: int = eqx.field(static=True, default=64)
    max_folds: int = eqx.field(static=True, default=12)
    cap_force: bool = eqx.field(static=True, default=True)
    m_bounds: tuple[float, float] = eqx.field(static=True, default=(0.01, 0.99))
    h_bounds: tuple[float, float] = eqx.field(static=True, default=(0.2, 6.0))
    grid: tuple[int, int] = eqx.field(static=True, default=(10, 12))
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-10)
    max_steps: int = eqx.field(static=True, default=256)

    def __check_init__(self):
        if self.hinge not in ("von_mises", "tresca", "printed"):
            raise ValueError(f"CrushOptions.hinge must be von_mises|tresca|printed, got {self.hinge!r}")
        if self.last_fold not in ("full", "drop"):
            raise ValueError(f"CrushOptions.last_fold must be full|drop, got {self.last_fold!r}")
        if self.n_gauss < 4 or self.max_folds < 1:
            raise ValueError("CrushOptions.n_gauss must be >= 4 and max_folds >= 1")
        lo, hi = self.m_bounds
        if not 0.0 < lo < hi < 1.0:
            raise ValueError(f"CrushOptions.m_bounds must satisfy 0 < lo < hi < 1, got {self.m_bounds}")
        lo, hi = self.h_bounds
        if not 0.0 < lo < hi:
            raise ValueError(f"CrushOptions.h_bounds must satisfy 0 < lo < hi, got {self.h_bounds}")
        if min(self.grid) < 2:
            raise ValueError(f"CrushOptions.grid needs >= 2 points per axis, got {self.grid}")
