"""Free parameters of a fit: which :class:`~neckjax.model.params.NeckParams` leaves move, and how.

A fit optimises an unconstrained vector ``z``. Each :class:`FreeParameter` owns one or more entries
of ``z`` and maps them onto joints of one field (``A_flex``, ``c_rot``, ``length`` ...) or onto the
head mass (``head_mass``: mass and, by ``with_head_mass``, inertia of the head):

* ``scale = true`` (default): the entry is a dimensionless **factor** on the nominal values,
  ``v_j = f · v_j,nominal``; bounds and priors are on the factor.
* ``scale = false``: the entry is the **value** in the field's unit (``unit`` must then be given
  and must equal the field's unit, e.g. ``"N m"`` for ``A_flex``); bounds are in that unit.
* ``shared = true`` (default): one entry for all the selected joints; ``false``: one per joint.

Transforms from the optimiser variable ``z`` to the factor or value ``v``:

==============  ==========================================  ==========================
``transform``   no bounds                                   bounds ``[lo, hi]``
==============  ==========================================  ==========================
``"log"``       ``v = exp(z)`` (start ``z = log v0``)        ``log v = log lo + (log hi - log lo) σ(z)``
``"interval"``  (bounds required)                            ``v = lo + (hi - lo) σ(z)``
``"none"``      ``v = z``                                    (bounds not allowed)
==============  ==========================================  ==========================

with σ the logistic function. A Gaussian prior (``prior_sd``) toward the nominal (thesis) value adds
the residual ``log(v / v0) / prior_sd`` (log transform) or ``(v - v0) / prior_sd`` to the fit.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from neckjax.model import muscles as _muscles
from neckjax.model.params import JOINT_NAMES, LINK_NAMES, N_LINKS, RANGES, NeckParams, with_head_mass

__all__ = ["FreeParameter", "ParameterMap", "FIELDS"]

#: fields a fit may free (vector fields, per joint or link) and their units
FIELDS = {name: RANGES[name][2] for name in (
    "length", "theta0", "mass", "inertia", "A_flex", "B_flex", "A_ext", "B_ext", "c_rot",
    "k_axial", "c_axial", "lim_flex", "lim_ext")}
FIELDS["head_mass"] = "kg"
FIELDS.update({name: RANGES[name][2] for name in _muscles.FIELDS})  # active muscles
#: scalar fields (one value for the whole neck: no joints)
SCALAR_FIELDS = tuple(n for n in _muscles.FIELDS if n != "w_musc")
_LINK_FIELDS = ("length", "mass", "inertia", "theta0")  # indexed by link name (or joint name)
TRANSFORMS = ("log", "interval", "none")
BOUND_FRACTION = 0.01  #: a fitted value this close to a bound (fraction of the range) is flagged


def _sigmoid(z):
    # jax.nn.sigmoid, not 1/(1 + exp(-z)): for z < -709 exp(-z) overflows and the derivative of
    # the latter is inf/inf = NaN, which forward mode spreads to every column (NaN * 0) of a fit's
    # Jacobian once an estimate runs onto a lower bound
    return jax.nn.sigmoid(z)


def _logit(p):
    return math.log(p / (1.0 - p))


@dataclasses.dataclass(frozen=True)
class FreeParameter:
    """One group of free entries (see the module docstring)."""

    name: str  #: field of NeckParams, or "head_mass"
    joints: tuple[int, ...] = tuple(range(N_LINKS))  #: joint (or link) indices, 0 = C7-T1
    shared: bool = True
    scale: bool = True
    transform: str = "log"
    bounds: tuple[float, float] | None = None
    prior_sd: float | None = None
    unit: str | None = None

    # ---- construction with errors that name the key --------------------------------------
    @classmethod
    def from_dict(cls, d: dict, where: str) -> "FreeParameter":
        known = {"name", "joints", "shared", "scale", "transform", "bounds", "prior_sd", "unit"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; known: {sorted(known)}")
        if "name" not in d:
            raise ValueError(f"{where}: missing key 'name' (one of {sorted(FIELDS)})")
        name = d["name"]
        if name not in FIELDS:
            raise ValueError(f"{where}.name: unknown parameter {name!r}; one of {sorted(FIELDS)}")
        joints = _joint_indices(d.get("joints", "all"), name, f"{where}.joints")
        scale = bool(d.get("scale", True))
        unit = d.get("unit")
        if not scale:
            if unit is None:
                raise ValueError(f"{where}.unit: required with scale = false (field {name!r} is in "
                                 f"[{FIELDS[name]}])")
            if _norm_unit(unit) != _norm_unit(FIELDS[name]):
                raise ValueError(f"{where}.unit: {name!r} is in [{FIELDS[name]}], got [{unit}]")
        elif unit is not None and _norm_unit(unit) not in ("", "1"):
            raise ValueError(f"{where}.unit: with scale = true the parameter is a dimensionless "
                             f"factor (unit '1'), got [{unit}]")
        transform = d.get("transform", "none" if name == "theta0" else "log")
        if transform not in TRANSFORMS:
            raise ValueError(f"{where}.transform: {transform!r} is not one of {TRANSFORMS}")
        bounds = d.get("bounds")
        if bounds is not None:
            if (not isinstance(bounds, (list, tuple)) or len(bounds) != 2
                    or not all(isinstance(b, (int, float)) for b in bounds)):
                raise ValueError(f"{where}.bounds: expected [lower, upper], got {bounds!r}")
            lo, hi = float(bounds[0]), float(bounds[1])
            if not lo < hi:
                raise ValueError(f"{where}.bounds: lower {lo:g} must be < upper {hi:g}")
            if transform == "log" and lo <= 0:
                raise ValueError(f"{where}.bounds: a log transform needs lower > 0, got {lo:g}")
            if transform == "none":
                raise ValueError(f"{where}.bounds: bounds need transform 'log' or 'interval'")
            bounds = (lo, hi)
        elif transform == "interval":
            raise ValueError(f"{where}.bounds: transform 'interval' needs bounds [lower, upper]")
        prior_sd = d.get("prior_sd")
        if prior_sd is not None and not (isinstance(prior_sd, (int, float)) and prior_sd > 0):
            raise ValueError(f"{where}.prior_sd: must be a number > 0, got {prior_sd!r}")
        shared = bool(d.get("shared", True))  # with scale = false: one common value (e.g. damping)
        return cls(name, joints, shared, scale, transform, bounds,
                   None if prior_sd is None else float(prior_sd), unit)

    # ---- labels and sizes -----------------------------------------------------------------
    @property
    def size(self) -> int:
        return 1 if (self.shared or self.name == "head_mass" or self.name in SCALAR_FIELDS) \
            else len(self.joints)

    def labels(self) -> list[str]:
        if self.name == "head_mass" or self.name in SCALAR_FIELDS:
            return [self.name]
        names = LINK_NAMES if self.name in _LINK_FIELDS else JOINT_NAMES
        if self.shared:
            sel = "all" if len(self.joints) == N_LINKS else ",".join(names[j] for j in self.joints)
            return [f"{self.name}[{sel}]"]
        return [f"{self.name}[{names[j]}]" for j in self.joints]

    @property
    def value_unit(self) -> str:
        return "1" if self.scale else FIELDS[self.name]

    # ---- transforms -----------------------------------------------------------------------
    def nominal_values(self, params: NeckParams) -> np.ndarray:
        """Per-joint nominal values [field unit] of the selected joints."""
        if self.name == "head_mass":
            return np.asarray(params.mass)[-1:].astype(float)
        if self.name in SCALAR_FIELDS:
            return np.atleast_1d(np.asarray(getattr(params, self.name), float))
        return np.asarray(getattr(params, self.name), float)[list(self.joints)]

    def start_value(self, params: NeckParams) -> np.ndarray:
        """The factor (1) or value at the nominal set, one per entry."""
        if self.scale:
            return np.ones(self.size)
        v = self.nominal_values(params)
        return np.full(1, float(np.mean(v))) if self.size == 1 else v

    def to_value(self, z):
        if self.transform == "none":
            return z
        if self.bounds is None:  # log
            return jnp.exp(z)
        lo, hi = self.bounds
        if self.transform == "log":
            return jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * _sigmoid(z))
        return lo + (hi - lo) * _sigmoid(z)

    def to_z(self, v) -> np.ndarray:
        v = np.asarray(v, float)
        if self.transform == "none":
            return v.copy()
        if self.bounds is None:
            return np.log(v)
        lo, hi = self.bounds
        if np.any(v <= lo) or np.any(v >= hi):
            raise ValueError(f"parameter {self.labels()[0]}: start value {v} is outside the bounds "
                             f"({lo:g}, {hi:g})")
        if self.transform == "log":
            p = (np.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo))
        else:
            p = (v - lo) / (hi - lo)
        return np.log(p / (1.0 - p))

    def at_bound(self, v: float) -> str:
        """"lower"/"upper" if ``v`` lies within BOUND_FRACTION of a bound, else ""."""
        if self.bounds is None:
            return ""
        lo, hi = self.bounds
        if self.transform == "log":
            p = (math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo))
        else:
            p = (v - lo) / (hi - lo)
        return "lower" if p < BOUND_FRACTION else "upper" if p > 1 - BOUND_FRACTION else ""

    def prior_residual(self, v, v0):
        if self.prior_sd is None:
            return jnp.zeros((0,))
        if self.transform == "log":
            return jnp.log(v / v0) / self.prior_sd
        return (v - v0) / self.prior_sd

    def apply(self, params: NeckParams, v) -> NeckParams:
        """``params`` with this group's joints set from ``v`` (factor or value per entry)."""
        if self.name == "head_mass":
            m0 = params.mass[-1]
            return with_head_mass(params, v[0] * m0 if self.scale else v[0])
        old = getattr(params, self.name)
        if self.name in SCALAR_FIELDS:
            new = old * v[0] if self.scale else v[0]
            return eqx.tree_at(lambda p: getattr(p, self.name), params, new)
        idx = jnp.asarray(self.joints)
        vj = jnp.broadcast_to(v, (len(self.joints),)) if self.size == 1 else v
        new = old.at[idx].set(old[idx] * vj if self.scale else vj)
        return eqx.tree_at(lambda p: getattr(p, self.name), params, new)


def _norm_unit(u: str) -> str:
    return str(u).replace("*", " ").replace("·", " ").replace("  ", " ").strip()


def _joint_indices(spec, name: str, where: str) -> tuple[int, ...]:
    if name == "head_mass":
        if spec not in ("all", "head", ["head"]):
            raise ValueError(f"{where}: head_mass has no joints (leave 'joints' out)")
        return (N_LINKS - 1,)
    if name in SCALAR_FIELDS:
        if spec != "all":
            raise ValueError(f"{where}: {name} is one value for the whole neck (leave 'joints' out)")
        return ()
    if spec == "all":
        return tuple(range(N_LINKS))
    items = [spec] if isinstance(spec, str) else spec
    if not isinstance(items, (list, tuple)) or not items:
        raise ValueError(f"{where}: expected \"all\" or a list of joint names, got {spec!r}")
    names = {n: i for i, n in enumerate(JOINT_NAMES)}
    if name in _LINK_FIELDS:
        names.update({n: i for i, n in enumerate(LINK_NAMES)})
    out = []
    for item in items:
        if item not in names:
            raise ValueError(f"{where}: unknown joint {item!r}; one of {list(JOINT_NAMES)}"
                             + (f" or links {list(LINK_NAMES)}" if name in _LINK_FIELDS else ""))
        out.append(names[item])
    if len(set(out)) != len(out):
        raise ValueError(f"{where}: a joint is listed twice: {items}")
    return tuple(sorted(out))


class ParameterMap:
    """``z`` (unconstrained, concatenated over the groups) ↔ NeckParams around a nominal set."""

    def __init__(self, nominal: NeckParams, groups: list[FreeParameter]):
        self.nominal = nominal
        self.groups = list(groups)
        seen = {}
        for g in self.groups:
            for j in (g.joints if g.name not in ("head_mass", *SCALAR_FIELDS) else (-1,)):
                key = ("mass" if g.name == "head_mass" else g.name, N_LINKS - 1 if j == -1 else j)
                if key in seen:
                    raise ValueError(f"parameters: {key[0]} at joint/link {key[1]} is freed twice "
                                     f"({seen[key]} and {g.labels()[0]})")
                seen[key] = g.labels()[0]
        for g in self.groups:
            if g.transform == "log" and not g.scale and np.any(g.nominal_values(nominal) <= 0):
                raise ValueError(f"parameter {g.labels()[0]}: log transform of a non-positive "
                                 "nominal value")
        self.labels = [lab for g in self.groups for lab in g.labels()]
        self._slices, k = [], 0
        for g in self.groups:
            self._slices.append(slice(k, k + g.size))
            k += g.size
        self.size = k
        self.v0 = [g.start_value(nominal) for g in self.groups]
        self._compiled: dict[str, object] = {}

    def compiled(self, name: str):
        """The method ``name`` (``params``, ``flat_values``, ``prior_jacobian``) as one compiled
        program, kept per map. Called on concrete values operation by operation, each of its JAX
        operations compiles a small program of its own in every process (tens of ms each, some
        forty in a fit's reports); inside a trace it is inlined like the method itself."""
        fn = self._compiled.get(name)
        if fn is None:
            fn = self._compiled[name] = jax.jit(getattr(self, name))
        return fn

    def z0(self, values=None) -> np.ndarray:
        """Start vector: nominal values (factors 1), or ``values`` (list per group)."""
        vals = self.v0 if values is None else values
        return np.concatenate([g.to_z(v) for g, v in zip(self.groups, vals)])

    def values(self, z) -> list:
        """Factor or value per group (jax arrays)."""
        return [g.to_value(z[s]) for g, s in zip(self.groups, self._slices)]

    def flat_values(self, z):
        return jnp.concatenate(self.values(z))

    def params(self, z) -> NeckParams:
        p = self.nominal
        for g, v in zip(self.groups, self.values(z)):
            p = g.apply(p, v)
        return p

    def prior_residuals(self, z):
        parts = [g.prior_residual(v, jnp.asarray(v0)) for g, v, v0 in
                 zip(self.groups, self.values(z), self.v0)]
        return jnp.concatenate(parts) if parts else jnp.zeros((0,))

    @property
    def n_prior(self) -> int:
        return sum(g.size for g in self.groups if g.prior_sd is not None)

    def value_jacobian(self, z) -> np.ndarray:
        """d v / d z (diagonal), for standard errors of v by the delta method."""
        return np.asarray(self.compiled("_value_jacobian")(jnp.asarray(z, float))).diagonal()

    def _value_jacobian(self, z):
        return jax.jacfwd(self.flat_values)(z)

    def prior_jacobian(self, z):
        """d(prior residuals)/dz, (n_prior, size)."""
        return jax.jacfwd(self.prior_residuals)(z)

    def bounds_z(self) -> list[tuple[float, float] | None]:
        """Per-entry sampling range in z for multistart (None: unbounded)."""
        out = []
        for g in self.groups:
            out += [(-4.0, 4.0) if g.bounds is not None else None] * g.size
        return out

    def describe(self, z) -> list[dict]:
        """Per entry: label, unit, value (factor or field value), the nominal value and
        ``at_bound`` ("lower"/"upper" within :data:`BOUND_FRACTION` of the transformed range)."""
        z = np.asarray(z, float)
        vals = np.asarray(self.compiled("flat_values")(jnp.asarray(z)))
        out, k = [], 0
        for g in self.groups:
            nominal = g.start_value(self.nominal)
            for i, lab in enumerate(g.labels()):
                out.append({"name": lab, "unit": g.value_unit, "value": float(vals[k]),
                            "nominal": float(nominal[i]), "transform": g.transform,
                            "scale": g.scale, "at_bound": g.at_bound(float(vals[k]))})
                k += 1
        return out
