"""Mixed-effects fit files (``[fit] kind = "mixed"``) and the per-subject problem they define.

A mixed fit file is a dynamic fit file (``fits/nbdl15g_frontal.toml`` documents the keys) whose
experiments all use ``inputs = "subjects"``, plus a ``[mixed]`` table:

``random``            labels of the free parameters with a random effect (≤ the number of
                      subjects − 1). Each must have ``transform = "log"`` without bounds
                      (log-normal: v_i = v_pop exp(b_i)) or ``transform = "none"`` (normal, for
                      angles): the population file then states the distribution exactly
``covariance``        ``"diagonal"`` (default) or ``"full"`` (Ω with correlations)
``residual``          ``"ar1"`` (default: per-channel SD and one lag-1 correlation) or ``"iid"``
                      (per-channel SD; the SEs are then inflated for the residuals' measured
                      serial correlation, :func:`neckjax.fit.mixed_run.serial_inflation`)
``omega0``            start SD of every random effect (z units, default 0.1)
``max_outer``         Lindstrom-Bates iterations (default 6); ``pnls_steps`` LM steps in each (2)
``ofv_tol``           converged when an iteration changes the OFV by less than this (default
                      0.05) and every variance parameter by less than ``theta_tol`` (0.01)
``pnls_rtol``         a PNLS stage ends early when an LM step lowers its cost by less than
                      this fraction (default 1e-6)
``drop_unsupported``  refit without the random effects the data cannot support (default true)
``omega_min``         ω below this (z units) is "not supported" (default 0.02)
``rse_max``           SE(log ω) above this is "not supported" (default 1.0: ω within a factor e)
``shrinkage_max``     EBE shrinkage 1 − SD(b̂)/ω above this is "not supported" (default 0.5: the
                      individual estimates keep less than half of the between-subject spread;
                      Savic & Karlsson 2009)
``vpc_subjects``      virtual subjects of the predictive check (default 1000), ``seed`` (0)
``posterior_draws``   draws of the population parameters from their approximate posterior
                      written to the population file (default 200)

The observations of subject i are their own measured curves (the experiment's per-subject
channels) on the ``[loss] dt`` grid inside the window, in SI units; the model of subject i is
simulated on their own T1 input. The priors of ``[[parameters]]`` act on the fixed effects.
"""

from __future__ import annotations

import copy
import hashlib
import json
import numpy as np

from neckjax.core.schema import Spec, parse

__all__ = ["MIXED_DEFAULTS", "MIXED_SPECS", "MixedConfig", "load_mixed", "is_mixed",
           "SubjectProblem"]


def _positive(default, help_):
    return Spec("float", default=default, lo=0.0, lo_open=True, help=help_)


#: the keys of ``[mixed]`` (:mod:`neckjax.core.schema` specs: type, bounds, default)
MIXED_SPECS = {
    "random": Spec("list[str]", default=[], help="free-parameter labels with a random effect"),
    "covariance": Spec("choice", default="diagonal", choices=("diagonal", "full")),
    "residual": Spec("choice", default="ar1", choices=("ar1", "iid")),
    "omega0": _positive(0.1, "start SD of every random effect (z units)"),
    "max_outer": Spec("int", default=6, lo=1, help="Lindstrom-Bates iterations"),
    "pnls_steps": Spec("int", default=2, lo=1, help="accepted LM steps per PNLS stage"),
    "drop_unsupported": Spec("bool", default=True),
    "omega_min": _positive(0.02, "omega below this (z units) is not supported"),
    "rse_max": _positive(1.0, "SE(log omega) above this is not supported"),
    "shrinkage_max": Spec("float", default=0.5, lo=0.0, hi=1.0,
                          help="EBE shrinkage above this is not supported"),
    "vpc_subjects": Spec("int", default=1000, lo=1),
    "seed": Spec("int", default=0, lo=0),
    "posterior_draws": Spec("int", default=200, lo=1),
    "ofv_tol": _positive(0.05, "OFV change of a converged iteration"),
    "theta_tol": _positive(0.01, "largest variance-parameter change of a converged iteration"),
    "pnls_rtol": _positive(1e-6, "a PNLS stage ends when a step gains less than this fraction"),
}  # fmt: skip
MIXED_DEFAULTS = {k: s.default for k, s in MIXED_SPECS.items()}
_LATER_KEYS = ("shrinkage_max",)


class MixedConfig:
    """A validated mixed fit file: ``fit`` (the dynamic :class:`~neckjax.fit.config.FitConfig` of
    the same file) and ``mixed`` (the ``[mixed]`` table with defaults)."""

    def __init__(self, fit, mixed: dict, source: str, digest: str):
        self.fit, self.mixed, self.source, self.hash = fit, mixed, source, digest

    @property
    def name(self) -> str:
        return self.fit.name


def is_mixed(path_or_name) -> bool:
    """True if the fit file (path or shipped name) has ``[fit] kind = "mixed"``."""
    from neckjax.core.resources import read_toml
    from neckjax.fit.config import resolve

    raw = read_toml(resolve(path_or_name), "fit config")
    return isinstance(raw.get("fit"), dict) and raw["fit"].get("kind") == "mixed"


def _err(src, key, msg):
    return ValueError(f"{src}: {key}: {msg}")


def load_mixed(path_or_name, *, run: dict | None = None, edit=None) -> MixedConfig:
    """Read and validate a mixed fit file (errors name the file and the key). ``edit(raw)``, if
    given, changes the file's parsed tables in place before validation (e.g. a reduced fit in a
    notebook: fewer parameters, one iteration); the hash then follows the edited content."""
    from neckjax.core.resources import read_toml
    from neckjax.fit.config import RUN_FIELDS, resolve, validate

    path = resolve(path_or_name)
    raw = read_toml(path, "fit config")
    src = str(path)
    raw = copy.deepcopy(raw)
    if edit is not None:
        edit(raw)
        src = f"{src} (edited)"
    if not (isinstance(raw.get("fit"), dict) and raw["fit"].get("kind") == "mixed"):
        raise _err(src, "fit.kind", "a mixed-effects fit needs kind = 'mixed'")
    mixed = raw.pop("mixed", None)
    if not isinstance(mixed, dict):
        raise _err(src, "mixed", "a [mixed] table is required (at least 'random')")
    # unknown keys, types and bounds, named as every table is (neckjax.core.schema)
    m = copy.deepcopy(parse(src, "mixed", mixed, MIXED_SPECS))
    raw["fit"]["kind"] = "dynamic"
    if run:
        bad = sorted(set(run) - set(RUN_FIELDS))
        if bad:
            raise ValueError(f"run options {bad} are not RunConfig fields {list(RUN_FIELDS)}")
        raw.setdefault("model", {}).update(run)
    fit = validate(raw, src, path.parent)
    for i, e in enumerate(fit["experiments"]):
        if e.get("inputs") != "subjects":
            raise _err(src, f"experiments[{i}].inputs", "a mixed fit needs inputs = 'subjects' "
                       "(each subject's own input and own response)")
    _check_random(src, fit, m["random"])
    # keys added after files were written count only when set otherwise (the hash of a file that
    # does not set them stays the same)
    hashed = {k: v for k, v in m.items() if not (k in _LATER_KEYS and v == MIXED_DEFAULTS[k])}
    digest = hashlib.sha256((fit.hash + json.dumps(hashed, sort_keys=True)).encode()).hexdigest()[:16]
    return MixedConfig(fit, m, src, digest)


def _check_random(src, fit, random):
    from neckjax.fit.parameters import FreeParameter

    groups = {}
    for i, p in enumerate(fit["parameters"]):
        g = FreeParameter.from_dict(p, f"{src}: parameters[{i}]")
        for lab in g.labels():
            groups[lab] = g
    if not isinstance(random, list) or not random or not all(isinstance(r, str) for r in random):
        raise _err(src, "mixed.random", "expected a non-empty list of free parameter labels, one of "
                   f"{list(groups)}")
    for r in random:
        if r not in groups:
            raise _err(src, "mixed.random", f"{r!r} is not a free parameter; one of {list(groups)}")
        g = groups[r]
        if not ((g.transform == "log" and g.bounds is None) or g.transform == "none"):
            raise _err(src, "mixed.random", f"{r!r} has transform {g.transform!r} with bounds "
                       f"{g.bounds}: a random effect needs transform 'log' without bounds "
                       "(log-normal) or 'none' (normal)")
    if len(set(random)) != len(random):
        raise _err(src, "mixed.random", f"a parameter is listed twice: {random}")


class SubjectProblem:
    """The subjects' data and the batched model of a mixed fit file.

    ``data`` (:class:`~neckjax.fit.mixed.MixedData`): every subject's own curves at the target
    points; ``jac_fn(Phi)`` → (J, f): one vmapped forward-mode solve of all subjects, each with
    its own parameter vector φ_i (optimiser scale) and its own T1 input; ``fwd_fn(Phi)`` → f: the
    same solves without derivatives (the LM trial points)."""

    def __init__(self, cfg: MixedConfig):
        import jax
        import jax.numpy as jnp

        from neckjax.fit.config import build_problem
        from neckjax.fit.mixed import MixedData
        from neckjax.fit.objective import lenient

        self.cfg = cfg
        self.problem, _ = build_problem(cfg.fit)
        self.pmap = self.problem.pmap
        fes = self.problem.experiments
        ids = [tuple(fe.subjects) for fe in fes]
        if len(set(ids)) != 1:
            raise ValueError(f"{cfg.source}: experiments: every experiment needs the same subjects, "
                             f"got {ids}")
        self.subjects = ids[0]
        self.targets = [tg for fe in fes for tg in fe.targets]
        ys, chan, first, names = [], [], [], []
        for fe in fes:
            for tg in fe.targets:
                ch = fe.experiment.channel(tg.channel)
                if len(ch.subjects) == 0:
                    raise ValueError(f"{cfg.source}: channel {tg.channel!r} of {fe.experiment.name!r}"
                                     " has no per-subject curves")
                rows = []
                for sid in self.subjects:
                    if sid not in ch.subject_ids:
                        raise ValueError(f"{cfg.source}: subject {sid} has no {tg.channel!r} curve")
                    t, y = ch.subjects[list(ch.subject_ids).index(sid)]
                    rows.append(np.interp(tg.t, t, y))
                ys.append(np.array(rows))
                chan.append(np.full(tg.t.size, len(names)))
                f0 = np.zeros(tg.t.size, bool)
                f0[0] = True
                first.append(f0)
                names.append(f"{fe.experiment.name}:{tg.channel}" if len(fes) > 1 else tg.channel)
        self.data = MixedData(np.concatenate(ys, axis=1), np.concatenate(chan),
                              np.concatenate(first), tuple(names))
        self.labels = list(self.pmap.labels)
        self.ridx = [self.labels.index(r) for r in cfg.mixed["random"]]
        prob = self.problem

        def predict(z, pulses):
            params = self.pmap.params(z)
            parts = []
            for fe, pulse in zip(fes, pulses):
                r = prob.simulate(params, fe, pulse=pulse)
                for tg in fe.targets:
                    y = tg.model_values(r)
                    parts.append(jnp.where(r.ok, y, jnp.nan))
            return jnp.concatenate(parts)

        self.predict = predict

        def one(z, pulses):
            return jax.jacfwd(lambda x: (predict(x, pulses), predict(x, pulses)), has_aux=True)(z)

        batched = lenient(jax.jit(jax.vmap(one)))
        forward = lenient(jax.jit(jax.vmap(predict)))
        pulses = tuple(fe.pulses for fe in fes)
        self.pulses = pulses
        self.jac_fn = lambda Phi: batched(Phi, pulses)
        self.fwd_fn = lambda Phi: forward(Phi, pulses)
        self.prior = self.pmap.prior_residuals
        self.n_subjects = len(self.subjects)

    def predict_loop(self, Phi):
        """Predictions subject by subject (no vmap), for the vmap = loop check."""
        import jax
        import jax.numpy as jnp

        out = []
        for i in range(self.n_subjects):
            pulses = tuple(jax.tree_util.tree_map(lambda x: x[i], p) for p in self.pulses)
            out.append(np.asarray(self.predict(jnp.asarray(Phi[i]), pulses)))
        return np.stack(out)

