"""What is measured from a state of the head-neck model (:class:`~neckjax.model.dynamics.HeadNeck`):
point motions relative to T1, occipital-condyle loads, joint angles and moments, energies.

:func:`outputs` evaluates everything at one (t, y), solving the dynamics for the accelerations;
:func:`loads_given_accelerations` takes the accelerations instead (no mass matrix), and
:func:`relative_kinematics` needs the state alone. Sign conventions: ``docs/model.md`` and
:class:`~neckjax.simulation.simulate.Response`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from neckjax.model import muscles as muscle_model
from neckjax.model import stiffness
from neckjax.model.dynamics import joint_angles, n_coords, unit_vectors, unpack
from neckjax.model.params import N_LINKS


def relative_kinematics(field, y):
    """What the state alone gives, without the dynamics: joint angles ``phi`` (8,) [rad] and
    the head position relative to T1 in T1 axes ``head_t1`` (2,) [m] (the chain with the
    angles relative to T1)."""
    st = unpack(y, field.model)
    e_rel, _ = unit_vectors(field.params.theta0 + st.dtheta)
    head_t1 = jnp.sum((field.params.length + st.ext)[:, None] * e_rel, 0)
    return {"phi": joint_angles(st.dtheta), "head_t1": head_t1}


def outputs(field, t, y):
    """Physical outputs at one (t, y); vmapped over the saved times by ``simulate``."""
    st = unpack(y, field.model)
    _, _, _, k = field.dynamics(t, y)
    out = _point_loads(field, st, k, k["qdd_lab"])
    p = field.params
    kinetic = 0.5 * k["qdot_lab"] @ (k["A"] @ k["qdot_lab"])
    potential = jnp.sum(
        stiffness.elastic_potential(k["phi"], p, field.law)
        + stiffness.limit_potential(k["phi"], p, field.limits)
    )
    if field.model == "2dof":
        potential = potential + 0.5 * jnp.sum(p.k_axial * st.ext**2)
    work_in = st.work_in
    extra = {}
    if field.muscles != "none":
        potential = potential + muscle_model.potential(p, k["phi"])
        _, activation, w_musc = muscle_model.muscle_state(y, n_coords(field.model))
        work_in = work_in + w_musc
        extra = dict(muscle_moment=k["musc"]["M"], muscle_activation=activation,
                     muscle_excitation=k["musc"]["u"], muscle_work=w_musc)
    return dict(
        out, head_t1=relative_kinematics(field, y)["head_t1"], phi_dot=k["phi_dot"],
        joint_moment=k["tau"], extension=st.ext, kinetic=kinetic, potential=potential,
        dissipated=st.dissipated, work_in=work_in, t1_rot=k["beta"], **extra,
    )  # fmt: skip


def loads_given_accelerations(field, t, y, qdd_rel):
    """The outputs of :func:`outputs` that need accelerations (``points``, ``points_vel``,
    ``points_acc``, ``oc_fx``, ``oc_fz``, ``oc_my``, ``head_rot``, ``head_rot_t1``, ``phi``,
    ``Theta``), with the generalized accelerations relative to T1 ``qdd_rel`` (n_coords,)
    [rad/s², m/s²] given instead of solved: no mass matrix. With ``qdd_rel`` of
    :meth:`~neckjax.model.dynamics.HeadNeck.dynamics` it equals :func:`outputs`; :mod:`neckjax.metrics.peak_windows` passes
    differences of the dense solution's rates, an estimate of the loads.

    ``qdd_rel`` of shape (m, n_coords): m sets of accelerations at the one state, every output
    with a leading axis m; the kinematics and joint moments are evaluated once for all of them."""
    st, k = field.kinematics(t, y)
    qdd_lab = qdd_rel.at[..., :N_LINKS].add(k["ddbeta"])
    if qdd_lab.ndim == 1:
        return _point_loads(field, st, k, qdd_lab)
    return jax.vmap(lambda q: _point_loads(field, st, k, q))(qdd_lab)


def _point_loads(field, st, k, qdd):
    """Point motions and occipital-condyle loads from the pieces ``k`` and q̈_lab ``qdd``."""
    p = field.params
    Theta, Theta_dot, l = k["Theta"], k["Theta_dot"], k["l"]
    e, nvec = unit_vectors(Theta)
    Theta_dd = qdd[:N_LINKS]
    l_dd = qdd[N_LINKS:] if field.model == "2dof" else jnp.zeros(N_LINKS)
    seg = l[:, None] * e
    seg_vel = (l * Theta_dot)[:, None] * nvec + st.ext_dot[:, None] * e
    seg_acc = (
        (l * Theta_dd)[:, None] * nvec
        - (l * Theta_dot**2)[:, None] * e
        + l_dd[:, None] * e
        + (2.0 * st.ext_dot * Theta_dot)[:, None] * nvec
    )
    zero = jnp.zeros((1, 2))
    points = jnp.concatenate([zero, jnp.cumsum(seg, 0)])
    points_vel = jnp.concatenate([zero, jnp.cumsum(seg_vel, 0)])
    points_acc = jnp.concatenate([zero, jnp.cumsum(seg_acc, 0)])
    # Occipital-condyle load: Newton on the head point mass, F_oc (neck on head) = m8 (r̈8 + a_T1 + g).
    a_field = jnp.stack([k["ax"], k["az"]])
    f_on_head = p.mass[-1] * (points_acc[-1] + a_field)
    rho = Theta[-1] - p.theta0[-1]  # head rotation from its initial orientation, lab axes
    x_h = jnp.stack([jnp.cos(rho), jnp.sin(rho)])
    z_h = jnp.stack([-jnp.sin(rho), jnp.cos(rho)])
    f_on_neck = -f_on_head
    return dict(
        Theta=Theta, head_rot=rho, head_rot_t1=jnp.sum(k["phi"]), phi=k["phi"],
        points=points, points_vel=points_vel, points_acc=points_acc,
        oc_fx=f_on_neck @ x_h, oc_fz=f_on_neck @ z_h, oc_my=-k["tau"][-1],
    )  # fmt: skip
