"""Fit objectives: residual vectors from experiments (dynamic) or moment-angle curves (static).

**Dynamic** (:class:`DynamicProblem`): each experiment's T1 input is simulated with the candidate
parameters, saved on a uniform grid ``t_k = k·dt`` from 0 to the end of its window, and every target
channel gives the SD-normalised corridor residuals

    r_k = √w · (y_model(t_k) − ȳ(t_k)) / max(s(t_k), s_floor),    t_k in the channel's window

with ȳ the corridor centre (experimental mean), s its half-width (1 SD for mean ± SD corridors,
half the polygon width for digitised corridors), ``s_floor = sd_floor · max s`` (keeps the near-zero
SD at t = 0 from dominating) and w the channel weight. The optional rating term is
``Σ w (1 − soft ISO/TS 18571)`` per channel (:func:`neckjax.metrics.rating.soft_iso18571`); it is not a sum
of squares, so LM cannot use it.

**Static** (:class:`StaticProblem`, ``fits/fsu_static.toml``): the Camacho law inverted,
``φ°(M) = ln(1 + M/A) / B`` per joint, summed over the joints of a multi-level specimen (O-C2 =
C0-C1 + C1-C2 in series), against the measured rotation at each measured moment, normalised by the
half-width of the upper/lower corridor.

Both give ``residuals(z)`` (data residuals followed by prior residuals), jit-able; the dynamic
problem's Jacobian is computed in forward mode (diffrax ``ForwardMode``) through a ``custom_jvp``, so
one Jacobian costs one batched forward solve and Gauss-Newton/LM/BFGS reuse it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from neckjax.fit.parameters import ParameterMap

__all__ = ["Target", "DynamicProblem", "StaticProblem", "forward_jacobian", "shared_jacobian"]

DEG = math.pi / 180.0
BAD_RESIDUAL = 1e3  #: residual assigned to every point of a failed solve (rejects the step)
REPORT_DT = 5e-4  #: [s] save spacing of the responses for plots, ratings and checks


from neckjax.core.errors import lenient_errors  # noqa: E402  (re-exported for the fit)


def lenient(f):
    """``f`` called under :func:`lenient_errors` (wrap jitted fit functions with it)."""

    @functools.wraps(f)
    def g(*args, **kwargs):
        with lenient_errors():
            return f(*args, **kwargs)

    return g


def forward_jacobian(f):
    """``f`` with a custom JVP that evaluates the full Jacobian by ``jax.jacfwd`` once.

    Linearising the wrapped function (optimistix' Gauss-Newton family) then computes the Jacobian in
    the primal pass, and each later Jacobian-vector product is a matrix product instead of a new
    forward solve; reverse mode (BFGS, optax) transposes the same matrix.
    """

    @jax.custom_jvp
    def g(z):
        return f(z)

    @g.defjvp
    def g_jvp(primals, tangents):
        (z,), (dz,) = primals, tangents
        J, r = jax.jacfwd(lambda x: (f(x), f(x)), has_aux=True)(z)
        J = jnp.where(jnp.isfinite(J), J, 0.0)  # a failed solve has constant (BAD) outputs
        return r, J @ dz

    return g


#: traces of the shared residual-and-Jacobian programs (one per problem and process; tests)
TRACES = {"outputs_and_jacobian": 0}


def shared_jacobian(f, n_out: int):
    """``f`` (R^p -> R^n_out) with a custom JVP, both halves served by ONE compiled program.

    The program ``z -> (f(z), ∂f/∂z(z))`` (``jax.jacfwd``, under :func:`lenient_errors`) is
    compiled once and run on the host through ``jax.pure_callback``; every traced use of the
    wrapper (the initial and final loss, each optimiser step, the uncertainty analysis, the profile
    re-fits: through the chain rule) calls that same executable instead of tracing and compiling
    the ODE solves into its own program. The primal and the Jacobian come from the same run, and
    the last few points are remembered, so LM's evaluation and linearisation at a point cost one
    run. A linear use transposes the matrix (reverse mode works as for :func:`forward_jacobian`).
    Non-finite Jacobian entries (a failed solve, whose outputs are constant) become 0.
    """
    def program_fn(z):
        TRACES["outputs_and_jacobian"] += 1
        def twice(x):  # f traced once, its value both the output and the aux
            y = f(x)
            return y, y

        J, y = jax.jacfwd(twice, has_aux=True)(z)
        return y, jnp.where(jnp.isfinite(J), J, 0.0)

    program = lenient(jax.jit(program_fn))
    memo: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def host(z):
        z = np.asarray(z, dtype=float)
        key = z.tobytes()
        if key not in memo:
            if len(memo) >= 8:
                memo.pop(next(iter(memo)))
            y, J = program(z)
            memo[key] = (np.asarray(y), np.asarray(J))
        return memo[key]

    def shapes(z):
        return (jax.ShapeDtypeStruct((n_out,), z.dtype),
                jax.ShapeDtypeStruct((n_out, z.shape[-1]), z.dtype))

    @jax.custom_jvp
    def g(z):
        return jax.pure_callback(lambda x: host(x)[0], shapes(z)[0], z)

    @g.defjvp
    def g_jvp(primals, tangents):
        (z,), (dz,) = primals, tangents
        y, J = jax.pure_callback(host, shapes(z), z)
        return y, J @ dz

    g.program = program
    return g


@dataclasses.dataclass(frozen=True)
class Target:
    """One channel of one experiment on the residual grid."""

    experiment: str
    channel: str
    response: str
    index: int | None
    idx: np.ndarray  #: indices into the experiment's save grid
    t: np.ndarray  #: [s]
    mean: np.ndarray  #: [SI]
    scale: np.ndarray  #: normalising half-width [SI], floored
    weight: float
    unit: str = ""
    plot_scale: float = 1.0
    plot_unit: str = ""

    def model_values(self, response):
        y = getattr(response, self.response)
        if self.index is not None:
            y = y[:, self.index]
        return y[self.idx]


def make_targets(exp, channels: dict[str, float], *, dt: float, window, sd_floor: float):
    """Save grid ``ts`` [s] and the Targets of ``exp`` for the weighted ``channels``."""
    t0, t1 = window
    ts = np.arange(int(math.floor(t1 / dt + 1e-9)) + 1) * dt
    targets = []
    for name, w in channels.items():
        ch = exp.channel(name)
        c = ch.corridor
        lo, hi = max(t0, c.t[0]), min(t1, c.t[-1])
        idx = np.flatnonzero((ts >= lo - 1e-12) & (ts <= hi + 1e-12))
        if idx.size < 3:
            raise ValueError(f"experiment {exp.name!r} channel {name!r}: fewer than 3 residual "
                             f"points in the window [{lo:g}, {hi:g}] s at dt = {dt:g} s")
        t = ts[idx]
        mean = np.interp(t, c.t, c.mid)
        half = 0.5 * np.interp(t, c.t, c.upper - c.lower)
        floor = sd_floor * float(np.max(half)) if np.max(half) > 0 else 1.0
        scale = np.maximum(half, floor)
        targets.append(Target(exp.name, name, ch.response, ch.index, idx, t, mean, scale,
                              float(w), ch.unit, ch.plot_scale, ch.plot_unit))
    return ts, targets


@dataclasses.dataclass
class FitExperiment:
    """An experiment prepared for fitting: its pulse, save grid and targets.

    With ``subjects`` (ids) and ``pulses`` (their T1 inputs, stacked for ``jax.vmap``) the residuals
    come from every subject's own input against the same corridors, each target with weight
    ``w/n`` (one vmapped solve for all n); ``experiment.pulse`` (the mean input) is then used only
    for the reports (ratings, overlays).
    """

    experiment: object  #: neckjax.experiments.catalog.Experiment
    ts: np.ndarray
    targets: list[Target]
    subjects: tuple[str, ...] = ()
    pulses: object = None  #: batched neckjax.simulation.pulse.Pulse, one member per subject

    @classmethod
    def with_subjects(cls, experiment, ts, targets, pulses: dict) -> "FitExperiment":
        """Per-subject inputs ``{id: Pulse}`` (same sample count) for ``experiment``'s targets."""
        from neckjax.simulation.pulse import stack_pulses

        if not pulses:
            raise ValueError(f"experiment {experiment.name!r}: no subject inputs")
        same = [dataclasses.replace(p, name=f"{experiment.name}-subjects") for p in pulses.values()]
        if len({p.t.shape for p in same}) > 1:
            raise ValueError(f"experiment {experiment.name!r}: the subject inputs have different "
                             f"sample counts {sorted({p.t.shape[0] for p in same})}")
        return cls(experiment, ts, targets, tuple(pulses), stack_pulses(same))

    def fit_targets(self) -> list[Target]:
        """The targets the residuals are made of (one copy per subject, weight w/n)."""
        if not self.subjects:
            return list(self.targets)
        n = len(self.subjects)
        return [dataclasses.replace(tg, experiment=f"{tg.experiment}[{sid}]", weight=tg.weight / n)
                for sid in self.subjects for tg in self.targets]


class DynamicProblem:
    """Residuals of simulated experiments against their corridors (see the module docstring)."""

    kind = "dynamic"

    def __init__(self, pmap: ParameterMap, experiments: list[FitExperiment], *, model="1dof",
                 law="camacho", limits="smooth", gravity=False, rtol=1e-5, atol=1e-7,
                 max_steps=16384, loss="corridor", rating_weight=1.0, **sim_kwargs):
        self.pmap = pmap
        self.experiments = experiments
        self.options = dict(model=model, law=law, limits=limits, gravity=bool(gravity),
                            rtol=float(rtol), atol=float(atol), max_steps=int(max_steps),
                            **sim_kwargs)
        self.loss = loss
        self.rating_weight = float(rating_weight)
        self.targets = [t for e in experiments for t in e.fit_targets()]
        self.n_data = sum(t.idx.size for t in self.targets)
        # one compiled program of all the solves and their Jacobian, shared by every fit step
        self._jac_outputs = shared_jacobian(self._outputs, self.n_data)

    # ---- simulation -------------------------------------------------------------------------
    def simulate(self, params, fe: FitExperiment, *, adjoint=None, throw=False, ts=None,
                 pulse=None):
        """``neckjax.simulate`` of ``fe`` (its experiment's pulse unless ``pulse`` is given)."""
        import diffrax

        from neckjax.simulation.simulate import simulate
        from neckjax.solvers.choice import sensitivity_solver

        options = dict(self.options)
        if adjoint is None:  # forward-mode Jacobians: Rosenbrock tangents with W held fixed
            options["solver"] = sensitivity_solver(options.get("solver"), options.get("model", "1dof"))
        # no peak grid: fit targets are values at the target times, never peaks, and a 20 us
        # grid would be saved (and carried through every Jacobian's tangents) for nothing
        return simulate(
            params, fe.experiment.pulse if pulse is None else pulse, ts=fe.ts if ts is None else ts,
            adjoint=diffrax.ForwardMode() if adjoint is None else adjoint, throw=throw,
            **{**options, "peak_dt": 0.0})

    def _outputs(self, z):
        """Model values at every target point, concatenated (a failed solve gives values whose
        residuals are ``BAD_RESIDUAL``, so the optimiser rejects the step)."""
        params = self.pmap.params(z)
        parts = []

        def add(r, tg, y):
            bad = tg.mean + BAD_RESIDUAL * tg.scale / math.sqrt(max(tg.weight, 1e-300))
            parts.append(jnp.where(r.ok & jnp.all(jnp.isfinite(y)), y, bad))

        for fe in self.experiments:
            if not fe.subjects:
                r = self.simulate(params, fe)
                for tg in fe.targets:
                    add(r, tg, tg.model_values(r))
                continue
            rs = jax.vmap(lambda pulse: self.simulate(params, fe, pulse=pulse))(fe.pulses)
            for b in range(len(fe.subjects)):  # same order as FitExperiment.fit_targets
                r = jax.tree_util.tree_map(lambda x: x[b], rs)
                for tg in fe.targets:
                    add(r, tg, tg.model_values(r))
        return jnp.concatenate(parts)

    def _split(self, y):
        out, k = [], 0
        for tg in self.targets:
            out.append(y[k:k + tg.idx.size])
            k += tg.idx.size
        return out

    def _residuals_from(self, y):
        return jnp.concatenate([math.sqrt(tg.weight) * (yt - tg.mean) / tg.scale
                                for tg, yt in zip(self.targets, self._split(y))])

    def _data_residuals(self, z):
        return self._residuals_from(self._jac_outputs(z))

    def residuals(self, z):
        """Data residuals (forward-mode Jacobian) followed by the prior residuals."""
        return jnp.concatenate([self._data_residuals(z), self.pmap.prior_residuals(z)])

    def _rating_from(self, y):
        from neckjax.metrics.rating import soft_iso18571

        total = 0.0
        for tg, yt in zip(self.targets, self._split(y)):
            total = total + tg.weight * (1.0 - soft_iso18571(jnp.asarray(tg.mean), yt))
        return self.rating_weight * total

    def rating_loss(self, z):
        """Σ_channels w·(1 − soft ISO/TS 18571) (differentiable surrogate)."""
        return self._rating_from(self._jac_outputs(z))

    def loss_fn(self, z):
        """Scalar objective: ½ Σ r² (corridor), the rating term, or both (+ the priors)."""
        y = self._jac_outputs(z)
        out = 0.5 * jnp.sum(self.pmap.prior_residuals(z) ** 2)
        if self.loss in ("corridor", "both"):
            out = out + 0.5 * jnp.sum(self._residuals_from(y) ** 2)
        if self.loss in ("rating", "both"):
            out = out + self._rating_from(y)
        return out

    @property
    def least_squares(self) -> bool:
        return self.loss == "corridor"

    # ---- evaluation for reports -------------------------------------------------------------
    def report_response(self, params, fe: FitExperiment, *, pulse=None,
                        dt_save: float = REPORT_DT):
        """Dense Response of ``fe`` (every ``dt_save`` over its window; ``pulse``: another input of
        the same sample count, e.g. a subject's) for plots, ratings and checks. Every call with the
        same shapes runs one compiled program."""
        import diffrax

        t1 = fe.experiment.window[1]
        ts = np.arange(int(round(t1 / dt_save)) + 1) * dt_save
        return self.simulate(params, fe, ts=ts[ts <= t1 + 1e-12], pulse=pulse,
                             adjoint=diffrax.RecursiveCheckpointAdjoint())

    def responses(self, z, *, dt_save: float = REPORT_DT):
        """:meth:`report_response` of every experiment (its own input) at ``z``."""
        params = self.pmap.compiled("params")(jnp.asarray(z, float))
        return [self.report_response(params, fe, dt_save=dt_save) for fe in self.experiments]

    def iso_ratings(self, z, responses=None) -> dict[str, dict[str, float]]:
        """Exact ISO/TS 18571 per experiment and fitted channel (of ``responses`` if given)."""
        from neckjax.experiments.catalog import rate

        out = {}
        responses = self.responses(z) if responses is None else responses
        for fe, r in zip(self.experiments, responses):
            chans = list(dict.fromkeys(t.channel for t in fe.targets))
            if not bool(r.ok):
                out[fe.experiment.name] = {c: float("nan") for c in chans}
                continue
            rat = rate(fe.experiment, r, chans)
            out[fe.experiment.name] = {c: float(rat[c].total) for c in chans}
        return out


# ---- static moment-angle fits --------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StaticCurve:
    """Measured rotation magnitudes [rad] at moment magnitudes [N m] for one specimen branch."""

    level: str
    branch: str  #: "flexion" or "extension"
    joints: tuple[int, ...]  #: model joints in series
    moment: np.ndarray
    angle: np.ndarray
    scale: np.ndarray  #: normalising half-width [rad]
    source: str


class StaticProblem:
    """Camacho law (inverted) against static FSU moment-angle curves (module docstring)."""

    kind = "static"

    def __init__(self, pmap: ParameterMap, curves: list[StaticCurve]):
        self.pmap = pmap
        self.curves = curves
        self.n_data = sum(c.moment.size for c in curves)
        self.loss = "corridor"

    @staticmethod
    def model_angle(params, curve: StaticCurve, moment):
        """Rotation [rad] of the joints in series at moment magnitude ``moment`` [N m]."""
        if curve.branch == "flexion":
            A, B = params.A_flex, params.B_flex
        else:
            A, B = params.A_ext, params.B_ext
        deg = sum(jnp.log1p(moment / A[j]) / B[j] for j in curve.joints)
        return deg * DEG

    def _data_residuals(self, z):
        params = self.pmap.params(z)
        return jnp.concatenate([
            (self.model_angle(params, c, jnp.asarray(c.moment)) - c.angle) / c.scale
            for c in self.curves])

    def residuals(self, z):
        return jnp.concatenate([self._data_residuals(z), self.pmap.prior_residuals(z)])

    def loss_fn(self, z):
        return 0.5 * jnp.sum(self.residuals(z) ** 2)

    least_squares = True
