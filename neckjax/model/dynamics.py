"""Equations of motion of the planar 8-link head-neck model (1-DOF and 2-DOF per joint).

Closed-form Lagrange equations (``docs/model.md`` §2, thesis App. 3.1/3.2 with typos D7-D18 fixed):

    A(Θ, l) q̈ + h(Θ, l, q̇) + Tᵀ τ(φ, φ̇) [+ k_e (l - l0) + c_e l̇] = Q(Θ, a_T1)

* Θ_i = θ_i + β(t): absolute link angle from +z in a frame that translates with T1 but does not
  rotate; θ_i is the angle relative to T1 (the generalized coordinate) and β the prescribed T1
  rotation (a rotating base, beyond the thesis, which ignores T1 rotation). Joint angles
  φ = T(θ - θ0) do not depend on β. Because A and h depend on angle differences only, the base
  rotation enters as Θ̈ = θ̈ + β̈ and Θ̇ = θ̇ + β̇ in the inertial terms, and through Θ in Q.
* A_kj = μ_kj l_k l_j cos(Θ_k - Θ_j) + δ_kj I_k, with the tail masses μ_kj = Σ_{i ≥ max(k,j)} m_i.
* Q_k = μ_k l_k (a_x cos Θ_k + (a_z + g) sin Θ_k): the inertial field -m a_T1 on every point mass,
  with the *measured* T1 acceleration (docs/model.md §3, D8: the thesis' eq 3.20 sign is for the
  field itself).
* τ = M(φ) + c φ̇ + M_lim(φ, φ̇): total joint moment, + extension.

Energy bookkeeping (frame translating with T1): d/dt (T + V) = P_in - P_diss with
P_in = q̇_labᵀ Q - β̇ τ_1 (field power plus the power of the prescribed T1 rotation, which acts on
the neck through the C7-T1 joint moment τ_1) and P_diss = Σ c φ̇² + Σ c_lim,gated φ̇² + Σ c_e l̇².
Both integrals are carried as two quadrature states so that the balance holds to solver tolerance.

State vector y (flat): [θ - θ0 (8), s (8, 2-DOF), θ̇ (8), ṡ (8, 2-DOF), E_diss, W_in] with the axial
extension scaled as s = (l - l0)/L_SCALE (mm), which keeps all components O(1e-3..1) for the error
control (docs/model.md §2.4).

Active muscles (``muscles="reflex"``, :mod:`neckjax.model.muscles`) add their joint moments τ_musc to
τ, append their states (delay chain, activation, muscle work W_musc) after W_in, put the
co-contraction energy into V and the muscle work into the reported ``work_in`` (W_in + W_musc), so
the balance T + V + E_diss = work_in still holds. With ``muscles="none"`` nothing changes.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from neckjax.core import linalg
from neckjax.model import muscles as muscle_model
from neckjax.model import stiffness
from neckjax.model.params import N_LINKS, NeckParams

GRAVITY = 9.80665  # [m/s^2]
L_SCALE = 1e-3  # [m] scale of the axial extension states (2-DOF)
MODELS = ("1dof", "2dof")

_IDX = np.arange(N_LINKS)
_MAXIDX = np.maximum.outer(_IDX, _IDX)
_T = np.eye(N_LINKS) - np.eye(N_LINKS, k=-1)  # incidence: φ = T (θ - θ0)
_TT = _T.T


def n_coords(model: str) -> int:
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; expected one of {MODELS}")
    return N_LINKS if model == "1dof" else 2 * N_LINKS


def tail_masses(mass):
    """μ_i = Σ_{j ≥ i} m_j [kg]."""
    return jnp.cumsum(mass[::-1])[::-1]


def angle_difference_trig(Theta):
    """(C, S) with C_kj = cos(Θ_k − Θ_j), S_kj = sin(Θ_k − Θ_j), through the angle-difference
    identities (C = c cᵀ + s sᵀ, S = s cᵀ − c sᵀ): 16 transcendentals instead of 128 per call
    (issue 21: 0.72 → 0.23 µs). S is exactly antisymmetric and C exactly symmetric."""
    s, c = jnp.sin(Theta)[:, None], jnp.cos(Theta)[:, None]
    return c * c.T + s * s.T, s * c.T - c * s.T


def unit_vectors(Theta):
    """e_j = (-sin Θ_j, cos Θ_j) along link j, n_j = ∂e_j/∂Θ_j = (-cos Θ_j, -sin Θ_j)."""
    s, c = jnp.sin(Theta), jnp.cos(Theta)
    return jnp.stack([-s, c], -1), jnp.stack([-c, -s], -1)


def mass_matrix(Theta, l, params: NeckParams, model: str):
    """Generalized mass matrix A [kg m², kg m, kg] for q = (Θ) or (Θ, l)."""
    mu = tail_masses(params.mass)[_MAXIDX]
    C, S = angle_difference_trig(Theta)
    a_tt = mu * jnp.outer(l, l) * C + jnp.diag(params.inertia)
    if model == "1dof":
        return a_tt
    a_tl = -mu * l[:, None] * S
    a_ll = mu * C
    return jnp.block([[a_tt, a_tl], [a_tl.T, a_ll]])


def velocity_terms(Theta, l, Theta_dot, l_dot, params: NeckParams, model: str):
    """Centripetal/Coriolis terms h = B q̇^[2] (docs/model.md §2.1/§2.2)."""
    mu = tail_masses(params.mass)[_MAXIDX]
    C, S = angle_difference_trig(Theta)
    w2 = Theta_dot**2
    h_t = l * ((mu * S * l[None, :]) @ w2)
    if model == "1dof":
        return h_t
    cor = 2.0 * Theta_dot * l_dot
    h_t = h_t + l * ((mu * C) @ cor)
    h_l = -(mu * C * l[None, :]) @ w2 + (mu * S) @ cor
    return jnp.concatenate([h_t, h_l])


def generalized_force(Theta, l, ax, az, params: NeckParams, model: str):
    """Generalized force of the inertial field -m a_T1 (and gravity folded into a_z)."""
    mu = tail_masses(params.mass)
    s, c = jnp.sin(Theta), jnp.cos(Theta)
    q_t = mu * l * (ax * c + az * s)
    if model == "1dof":
        return q_t
    return jnp.concatenate([q_t, mu * (ax * s - az * c)])


def joint_angles(dtheta):
    """φ = T (θ - θ0): φ_1 = Δθ_1, φ_i = Δθ_i - Δθ_{i-1}."""
    return jnp.diff(dtheta, prepend=0.0)


def transpose_incidence(tau):
    """(Tᵀ τ)_k = τ_k - τ_{k+1}, τ_9 ≡ 0."""
    return tau - jnp.append(tau[1:], 0.0)


def joint_moment(phi, phi_dot, params: NeckParams, law: str, limits: str):
    """Total joint moment τ [N·m] = elastic + damping + stop, + extension."""
    return (
        stiffness.elastic_moment(phi, params, law)
        + params.c_rot * phi_dot
        + stiffness.limit_moment(phi, phi_dot, params, limits)
    )


class State(eqx.Module):
    """Unpacked state with physical units (angles relative to T1 unless 'lab')."""

    dtheta: jnp.ndarray  # θ - θ0 [rad]
    theta_dot: jnp.ndarray  # [rad/s]
    ext: jnp.ndarray  # l - l0 [m]
    ext_dot: jnp.ndarray  # [m/s]
    dissipated: jnp.ndarray  # [J]
    work_in: jnp.ndarray  # [J]


def unpack(y, model: str) -> State:
    n = N_LINKS
    if model == "1dof":
        z = jnp.zeros(n, y.dtype)
        return State(y[:n], y[n : 2 * n], z, z, y[2 * n], y[2 * n + 1])
    return State(
        y[:n], y[2 * n : 3 * n], y[n : 2 * n] * L_SCALE, y[3 * n : 4 * n] * L_SCALE, y[4 * n], y[4 * n + 1]
    )


def accelerations_from_rates(dv, model: str):
    """Generalized accelerations relative to T1 (n_coords,) [rad/s², m/s²] from the time
    derivative ``dv`` of the rate block ``y[n_coords : 2 n_coords]`` of the state (the axial
    rates are stored divided by L_SCALE)."""
    if model == "1dof":
        return dv
    return dv.at[..., N_LINKS:].multiply(L_SCALE)


def initial_state(model: str, dtype=jnp.float64, muscles: str = "none"):
    return jnp.zeros(2 * n_coords(model) + 2 + muscle_model.n_states(muscles), dtype)


class HeadNeck(eqx.Module):
    """Vector field dy/dt = f(t, y) of the head-neck model driven by a T1 :class:`~neckjax.simulation.pulse.Pulse`."""

    params: NeckParams
    pulse: "object"  # neckjax.simulation.pulse.Pulse
    model: str = eqx.field(static=True, default="1dof")
    law: str = eqx.field(static=True, default="camacho")
    limits: str = eqx.field(static=True, default="smooth")
    gravity: bool = eqx.field(static=True, default=False)
    muscles: str = eqx.field(static=True, default="none")  # "none" or "reflex"

    def __check_init__(self):
        n_coords(self.model)
        muscle_model.check(self.muscles)
        if self.law not in stiffness.LAWS:
            raise ValueError(f"unknown law {self.law!r}; expected one of {stiffness.LAWS}")
        if self.limits not in stiffness.LIMITS:
            raise ValueError(f"unknown limits {self.limits!r}; expected one of {stiffness.LIMITS}")

    # -- pieces shared by the vector field and the outputs ---------------------------------------
    def base(self, t):
        ax, az = self.pulse.accel(t)
        if self.gravity:
            az = az + GRAVITY
        if self.pulse.has_rotation:
            beta, dbeta, ddbeta = self.pulse.rotation(t)
            beta = beta - self.pulse.theta[0]
        else:
            beta = dbeta = ddbeta = jnp.zeros((), jnp.result_type(t, float))
        return ax, az, beta, dbeta, ddbeta

    def kinematics(self, t, y):
        """(state, pieces) at (t, y) that need no mass matrix: base motion, lab angles and rates,
        link lengths, joint angles and moments (muscles included)."""
        p = self.params
        st = unpack(y, self.model)
        ax, az, beta, dbeta, ddbeta = self.base(t)
        Theta = p.theta0 + st.dtheta + beta
        Theta_dot = st.theta_dot + dbeta
        l = p.length + st.ext
        phi = joint_angles(st.dtheta)
        phi_dot = joint_angles(st.theta_dot)
        tau = joint_moment(phi, phi_dot, p, self.law, self.limits)
        musc = None
        if self.muscles != "none":  # active moment on the joints (neckjax.model.muscles)
            z = y[2 * n_coords(self.model) + 2 :]
            tau_m, dz, musc = muscle_model.evaluate(p, z, Theta[-1] - p.theta0[-1], Theta_dot[-1],
                                                    phi, phi_dot)
            tau = tau + tau_m
            musc["dz"] = dz
        return st, dict(Theta=Theta, Theta_dot=Theta_dot, l=l, phi=phi, phi_dot=phi_dot, tau=tau,
                        ax=ax, az=az, beta=beta, dbeta=dbeta, ddbeta=ddbeta, musc=musc)

    def _terms(self, t, y):
        """The pieces of A q̈_lab = g: mass matrix A, right-hand side g = Q - h - internal, the power
        terms and β̈ (nothing here solves a linear system)."""
        p = self.params
        st, kin = self.kinematics(t, y)
        Theta, Theta_dot, l, phi, phi_dot, tau = (
            kin[k] for k in ("Theta", "Theta_dot", "l", "phi", "phi_dot", "tau"))
        ax, az, dbeta, ddbeta = kin["ax"], kin["az"], kin["dbeta"], kin["ddbeta"]
        A = mass_matrix(Theta, l, p, self.model)
        h = velocity_terms(Theta, l, Theta_dot, st.ext_dot, p, self.model)
        Q = generalized_force(Theta, l, ax, az, p, self.model)
        internal = transpose_incidence(tau)
        if self.model == "2dof":
            internal = jnp.concatenate([internal, p.k_axial * st.ext + p.c_axial * st.ext_dot])
        qdot_lab = Theta_dot if self.model == "1dof" else jnp.concatenate([Theta_dot, st.ext_dot])
        p_in = qdot_lab @ Q - dbeta * tau[0]
        c_gate = stiffness.limit_damping(phi, p, self.limits)
        p_diss = jnp.sum((p.c_rot + c_gate) * phi_dot**2)
        if self.model == "2dof":
            p_diss = p_diss + jnp.sum(p.c_axial * st.ext_dot**2)
        return A, Q - h - internal, p_in, p_diss, ddbeta, dict(kin, A=A, qdot_lab=qdot_lab)

    def dynamics(self, t, y):
        """Return (q̈_rel, power terms, kinematic pieces) at (t, y)."""
        A, g, p_in, p_diss, ddbeta, kin = self._terms(t, y)
        # LU, not Cholesky: reverse mode through jax.scipy.linalg's Cholesky gave wrong gradients
        # of the solve (design FD test, 2026-12-16), and its batched JVP is slow.
        qdd_lab = linalg.solve(A, g)  # LAPACK, or in-graph in a loop kernel (core.loop_kernels)
        qdd_rel = qdd_lab.at[:N_LINKS].add(-ddbeta)
        return qdd_rel, p_in, p_diss, dict(kin, qdd_lab=qdd_lab)

    def _assemble(self, y, qdd_rel, extra):
        n = n_coords(self.model)
        if self.model == "2dof":
            qdd_rel = qdd_rel.at[N_LINKS:].divide(L_SCALE)
        return jnp.concatenate([y[n : 2 * n], qdd_rel, extra])

    def __call__(self, t, y, args=None):
        qdd, p_in, p_diss, k = self.dynamics(t, y)
        return self._assemble(y, qdd, self._extra(p_in, p_diss, k["musc"]))

    def _extra(self, p_in, p_diss, musc):
        """Derivatives of the states after (q, q̇): the energy quadratures, then the muscle states."""
        e = jnp.stack([p_diss, p_in])
        return e if self.muscles == "none" else jnp.concatenate([e, musc["dz"]])

    def value_and_jacobian(self, t, y, args=None):
        """(f, ∂f/∂t, ∂f/∂y) at (t, y), for the Rosenbrock solvers (:mod:`neckjax.solvers`).

        The closed form (:meth:`_closed_form_jacobian`), passive or with the reflex muscles. It
        equals ``jax.jacfwd`` of ``__call__`` and an implicit-differentiation reference to
        round-off (``tests/test_solvers.py``).
        """
        return self._closed_form_jacobian(t, y)

    def _closed_form_jacobian(self, t, y):
        """Closed-form (f, ∂f/∂t, ∂f/∂y) of the model, passive or with the reflex muscles.

        With M_c = μ∘cos(Θ_k−Θ_j), M_s = μ∘sin(Θ_k−Θ_j) and u fixed, ∂(M_c u)/∂Θ = −diag(M_s u) +
        M_s diag(u) and ∂(M_s u)/∂Θ = diag(M_c u) − M_c diag(u); every term of the residual
        ρ = Q − h − A q̈ (at fixed q̈) is of the form diag(l)^{0,1} M_{c,s} (l^{0,1} ∘ u), so its
        Jacobian with respect to Θ, l, Θ̇, l̇ is a handful of 8×8 products (docs/model.md §2). The
        joint moments are element-wise in (φ, φ̇), so ∂(Tᵀτ)/∂Δθ = Tᵀ diag(∂τ/∂φ) T (tridiagonal)
        with the diagonal from one forward-mode pass. ∂f/∂t enters through the pulse (ȧ, and β̇,
        β̈, β⃛ of the T1 rotation). About 8× cheaper than forward mode over all states at 2-DOF.

        Muscles (:mod:`neckjax.model.muscles`): τ_m = w (S(M_tone + a) + k_cocon s) with s = wᵀφ
        adds k_cocon (Tᵀw)(Tᵀw)ᵀ to the joint stiffness and −Tᵀw S' to the activation column; the
        muscle states' rows (lag chain, activation, muscle power −M ṡ) are linear or rank one.
        """
        p = self.params
        two = self.model == "2dof"
        st = unpack(y, self.model)
        one = jnp.ones_like(t)
        (ax, az, beta, dbeta, ddbeta), (ax_t, az_t, beta_t, dbeta_t, ddbeta_t) = jax.jvp(
            self.base, (t,), (one,))
        Theta = p.theta0 + st.dtheta + beta
        w = st.theta_dot + dbeta
        l = p.length + st.ext
        v = st.ext_dot
        phi, phi_dot = joint_angles(st.dtheta), joint_angles(st.theta_dot)
        ones = jnp.ones_like(phi)

        def tau_fn(a, b):
            return joint_moment(a, b, p, self.law, self.limits)

        tau, tau_phi = jax.jvp(lambda a: tau_fn(a, phi_dot), (phi,), (ones,))
        tau_phid = jax.jvp(lambda b: tau_fn(phi, b), (phi_dot,), (ones,))[1]
        c_gate, c_gate_phi = jax.jvp(
            lambda a: stiffness.limit_damping(a, p, self.limits), (phi,), (ones,))
        n = n_coords(self.model)
        active = self.muscles != "none"
        if active:
            zm = y[2 * n + 2 :]
            tau_m, dz, musc = muscle_model.evaluate(p, zm, Theta[-1] - p.theta0[-1], w[-1], phi,
                                                    phi_dot)
            s_m = jax.jvp(lambda m: muscle_model.saturate(m, p.M_flex_max, p.M_ext_max),
                          (p.M_tone + zm[muscle_model.N_DELAY],), (jnp.ones_like(t),))[1]  # S'
            tw = transpose_incidence(p.w_musc)  # ∂s/∂Δθ = Tᵀw
            tau = tau + tau_m

        mu_d = tail_masses(p.mass)
        mu = mu_d[_MAXIDX]
        C, S = angle_difference_trig(Theta)
        Mc, Ms = mu * C, mu * S
        sn, cs = jnp.sin(Theta), jnp.cos(Theta)
        L = l[:, None]  # row scaling diag(l) ·
        diag = jnp.diag

        def d_mc(u):  # ∂(M_c u)/∂Θ
            return Ms * u[None, :] - diag(Ms @ u)

        def d_ms(u):  # ∂(M_s u)/∂Θ
            return diag(Mc @ u) - Mc * u[None, :]

        u1 = l * w**2
        # the same A, h, Q as the vector field (one place for the equations of motion)
        A = mass_matrix(Theta, l, p, self.model)
        Q = generalized_force(Theta, l, ax, az, p, self.model)
        internal = transpose_incidence(tau)
        if two:
            u2 = 2.0 * w * v
            internal = jnp.concatenate([internal, p.k_axial * st.ext + p.c_axial * v])
        g = Q - velocity_terms(Theta, l, w, v, p, self.model) - internal
        Q_t, Q_l = Q[:N_LINKS], Q[N_LINKS:]
        lu = linalg.lu_factor(A)  # LU: see dynamics() on Cholesky
        qdd = linalg.lu_solve(lu, g)
        alpha = qdd[:N_LINKS]
        la = l * alpha
        dQt_dTh = mu_d * l * (az * cs - ax * sn)  # diagonal
        # theta rows of ρ = Q - h - A q̈ (inertial part), columns Θ and Θ̇
        D_tT = diag(dQt_dTh) - L * d_ms(u1) - L * d_mc(la)
        D_tw = -L * Ms * (2.0 * l * w)[None, :]
        if two:
            lam = qdd[N_LINKS:]
            dQl_dTh = mu_d * (ax * cs + az * sn)  # = ∂Q_t/∂l, diagonal
            D_tT = D_tT - L * d_mc(u2) + L * d_ms(lam)
            D_tw = D_tw - L * Mc * (2.0 * v)[None, :]
            D_tl = (diag(dQl_dTh - Ms @ u1 - Mc @ u2 - Mc @ la + Ms @ lam)
                    - L * Ms * (w**2)[None, :] - L * Mc * alpha[None, :])
            D_tv = -L * Mc * (2.0 * w)[None, :]
            D_lT = diag(dQl_dTh) + d_mc(u1) - d_ms(u2) - d_ms(la) - d_mc(lam)
            D_ll = Mc * (w**2)[None, :] - Ms * alpha[None, :] - diag(p.k_axial * ones)
            D_lw = Mc * (2.0 * l * w)[None, :] - Ms * (2.0 * v)[None, :]
            D_lv = -Ms * (2.0 * w)[None, :] - diag(p.c_axial * ones)
        # joint moments: Tᵀ diag(∂τ) T
        K_phi = _TT @ (tau_phi[:, None] * _T)
        K_phid = _TT @ (tau_phid[:, None] * _T)
        if active:
            K_phi = K_phi + p.k_cocon * tw[:, None] * tw[None, :]
        # ∂ρ/∂t: β shifts every Θ, β̇ every Θ̇, and the pulse acceleration enters Q
        r_t = D_tT @ (beta_t * ones) + D_tw @ (dbeta_t * ones) + mu_d * l * (ax_t * cs + az_t * sn)
        if not two:
            r_y = jnp.concatenate([D_tT - K_phi, D_tw - K_phid], axis=1)
        else:
            r_t = jnp.concatenate([r_t, D_lT @ (beta_t * ones) + D_lw @ (dbeta_t * ones)
                                   + mu_d * (ax_t * sn - az_t * cs)])
            r_y = jnp.block([
                [D_tT - K_phi, L_SCALE * D_tl, D_tw - K_phid, L_SCALE * D_tv],
                [D_lT, L_SCALE * D_ll, D_lw, L_SCALE * D_lv],
            ])  # fmt: skip
        r_e = jnp.zeros((r_y.shape[0], 2), y.dtype)  # nothing depends on the energy states
        if active:  # ∂ρ/∂a = −Tᵀw S' on the rotation rows
            r_a = jnp.zeros((r_y.shape[0], muscle_model.N_STATES), y.dtype)
            r_e = jnp.concatenate([r_e, r_a.at[:N_LINKS, muscle_model.N_DELAY].set(-tw * s_m)], 1)
        R = linalg.lu_solve(lu, jnp.concatenate([r_t[:, None], r_y, r_e], axis=1))
        R = R.at[:N_LINKS, 0].add(-ddbeta_t)  # q̈_rel = q̈_lab - β̈(t)

        # energy quadratures: P_diss = Σ (c + c_gate) φ̇² + Σ c_e l̇², P_in = q̇_labᵀ Q − β̇ τ_1
        gate = p.c_rot + c_gate
        p_diss = jnp.sum(gate * phi_dot**2)
        dpd_dth = transpose_incidence(c_gate_phi * phi_dot**2)
        dpd_dw = transpose_incidence(2.0 * gate * phi_dot)
        p_in = w @ Q_t - dbeta * tau[0]
        dpi_dTh = w * dQt_dTh
        dpi_dw = Q_t
        e1 = jnp.zeros_like(phi).at[0].set(1.0)
        dpi_dth = dpi_dTh - dbeta * tau_phi[0] * e1
        dpi_dthd = dpi_dw - dbeta * tau_phid[0] * e1
        if active:  # τ_1 holds w_1 (M + k_cocon s)
            dpi_dth = dpi_dth - dbeta * p.w_musc[0] * p.k_cocon * tw
        pin_t = beta_t * jnp.sum(dpi_dTh) + dbeta_t * jnp.sum(dpi_dw) - dbeta_t * tau[0]
        pin_t = pin_t + w @ (mu_d * l * (ax_t * cs + az_t * sn))
        zero = jnp.zeros_like(phi)
        if not two:
            e_y = jnp.stack([jnp.concatenate([dpd_dth, dpd_dw]),
                             jnp.concatenate([dpi_dth, dpi_dthd])])
        else:
            p_diss = p_diss + jnp.sum(p.c_axial * v**2)
            p_in = p_in + v @ Q_l
            dpi_dth = dpi_dth + v * dQl_dTh
            pin_t = (pin_t + beta_t * jnp.sum(v * dQl_dTh)
                     + v @ (mu_d * (ax_t * sn - az_t * cs)))
            e_y = jnp.stack([
                jnp.concatenate([dpd_dth, zero, dpd_dw, L_SCALE * 2.0 * p.c_axial * v]),
                jnp.concatenate([dpi_dth, L_SCALE * w * dQl_dTh, dpi_dthd, L_SCALE * Q_l]),
            ])  # fmt: skip
            R = R.at[N_LINKS:].divide(L_SCALE)
        e_y = jnp.concatenate([e_y, jnp.zeros((2, 2), y.dtype)], axis=1)
        e_t = jnp.stack([jnp.zeros_like(pin_t), pin_t])
        extra = jnp.stack([p_diss, p_in])
        rows = [jnp.concatenate([e_t[:, None], e_y], axis=1)]
        if active:
            a_col = jnp.zeros(muscle_model.N_STATES, y.dtype).at[muscle_model.N_DELAY].set(
                -dbeta * p.w_musc[0] * s_m)
            rows = [jnp.concatenate([rows[0], jnp.stack([jnp.zeros_like(a_col), a_col])], 1),
                    self._muscle_rows(y, musc, s_m, tw, beta_t, dbeta_t)]
            extra = jnp.concatenate([extra, dz])
        f = self._assemble(y, qdd.at[:N_LINKS].add(-ddbeta), extra)
        top = jnp.zeros((n, 1 + y.shape[0]), y.dtype).at[:, 1 + n : 1 + 2 * n].set(jnp.eye(n))
        full = jnp.concatenate([top, R, *rows])
        return f, full[:, 0], full[:, 1:]

    def _muscle_rows(self, y, musc, s_m, tw, beta_t, dbeta_t):
        """[∂ż/∂t, ∂ż/∂y] of the muscle states ż = (lag chain, activation, muscle power).

        u = k_vest ρ + c_vest ρ̇ + k_prop s + c_prop ṡ with ρ = Δθ_head + β (+ t through β, β̇);
        ẋ_1 = (u − x_1)/τ_s, ẋ_i = (x_{i−1} − x_i)/τ_s, ȧ = (x_n − a)/τ_act, Ẇ = −M ṡ.
        """
        p, nd, ns = self.params, muscle_model.N_DELAY, muscle_model.N_STATES
        n = n_coords(self.model)
        tau_s = p.t_delay / nd
        head = jnp.zeros(N_LINKS, y.dtype).at[-1].set(1.0)
        J = jnp.zeros((ns, 1 + y.shape[0]), y.dtype)
        c_q, c_v, c_z = 1, 1 + n, 1 + 2 * n + 2  # column offsets of Δθ, θ̇ and the muscle states
        J = J.at[0, 0].set((p.k_vest * beta_t + p.c_vest * dbeta_t) / tau_s)
        J = J.at[0, c_q : c_q + N_LINKS].set((p.k_vest * head + p.k_prop * tw) / tau_s)
        J = J.at[0, c_v : c_v + N_LINKS].set((p.c_vest * head + p.c_prop * tw) / tau_s)
        i = jnp.arange(nd)
        J = J.at[i, c_z + i].set(-1.0 / tau_s)
        J = J.at[i[1:], c_z + i[:-1]].set(1.0 / tau_s)
        J = J.at[nd, c_z + nd - 1].set(1.0 / p.tau_act)
        J = J.at[nd, c_z + nd].set(-1.0 / p.tau_act)
        J = J.at[nd + 1, c_v : c_v + N_LINKS].set(-musc["M"] * tw)
        return J.at[nd + 1, c_z + nd].set(-s_m * musc["s_dot"])

    # -- outputs (neckjax.model.outputs) ---------------------------------------------------------
    def relative_kinematics(self, y):
        """Joint angles and the head position in T1 axes from the state alone
        (:func:`neckjax.model.outputs.relative_kinematics`)."""
        from neckjax.model import outputs

        return outputs.relative_kinematics(self, y)

    def outputs(self, t, y):
        """Physical outputs at one (t, y) (:func:`neckjax.model.outputs.outputs`); vmapped over
        the saved times by ``simulate``."""
        from neckjax.model import outputs

        return outputs.outputs(self, t, y)

    def loads_given_accelerations(self, t, y, qdd_rel):
        """The outputs that need accelerations, with q̈ relative to T1 given instead of solved
        (:func:`neckjax.model.outputs.loads_given_accelerations`)."""
        from neckjax.model import outputs

        return outputs.loads_given_accelerations(self, t, y, qdd_rel)
