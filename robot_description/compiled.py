"""The robot's reduced dynamics (eq. 5) compiled with Numba, for the loops that need speed.

Pinocchio stays the reference: `DuctRobot` computes everything through it, and the tests check
this module against it (M̄, C̄ q̇r, Ḡ, q̈1 to ≈ 1e-12 at random states). What this module adds is
the same algorithms — the composite-rigid-body algorithm for M and a recursive Newton–Euler pass
for the rest — as Numba functions that other compiled code (the control law, the plant's RK4,
the batch headless loop) calls without going back to Python: a Pinocchio call from Python costs
more in call overhead than the computation does compiled (q̈1 ≈ 9 µs through Pinocchio's Python
binding here; a whole plant period of 8 evaluations ≈ 7.5 µs compiled).

How it is made fast (measured with perf, see README "Measured figures"): the passes (`kinematics`,
`mass_matrix`, `rnea`) are inlined into `forward_dynamics` and `reduced_terms_into`, which are
compiled without Numba's reference counting (`_nrt=False`: they allocate nothing; their scratch
is the model's `work_` arrays) — with it, each inlined pass took and released a reference to
every one of the model's arrays, atomically, and that was two thirds of a plant period. Rows are
passed as (array, index), never as views, for the same reason. The passes run on the five
reduced coordinates' subspaces S̄ = S S_v directly, and spatial inertias are kept as (m, h, Ī).

The model is read from the Pinocchio model `DuctRobot` builds from the URDF (joint tree, joint
placements, joint types and axes, body inertias, including a payload or mass scale it carries),
so the URDF stays the one source of truth. Supported joints: Pinocchio's planar joint (the root)
and revolute joints about a principal axis (RX/RY/RZ and their unbounded forms) — what
`generate_urdf.py` writes. Anything else raises `UnsupportedModel` and callers keep to Pinocchio.

Conventions as Pinocchio's: spatial vectors (linear, angular), here all expressed in the world
frame at the world origin; gravity (0, 0, −9.81). The dynamics are evaluated with the wheel
angles at zero (as `DuctRobot` does; the wheels are axisymmetric).

The Coriolis factorisation. C̄ q̇r = S_vᵀ C(q, v) S_v q̇r uses, for every body, the body-level
factor B(I, v) u = ½ [v ×* (I u) + u ×* (I v) − I (v × u)] with Ṡ = v × S for the joint
subspaces: the factorisation Pinocchio's `computeCoriolisMatrix` computes (Ṁ − 2C skew), so the
controller's C̄ q̇1d is the same number either way (tested).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from robot_description.numba_cache import configure as configure_numba_cache

configure_numba_cache()  # before any njit(cache=True): see robot_description.numba_cache
PLANAR, REVOLUTE = 0, 1
_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


class UnsupportedModel(ValueError):
    """The Pinocchio model has a joint type this module does not implement."""


def _workspace(nj: int, nv: int) -> tuple:
    """The `work_` arrays of a `CompiledModel`, in its field order."""
    return (
        np.zeros((nj, 3, 3)), np.zeros((nj, 3)), np.zeros((nv, 6)), np.zeros((nj, 13)),
        np.zeros((nj, 13)), np.zeros((nj, 6)), np.zeros((nj, 6)),
        np.zeros((nj, 6)), np.zeros((nj, 6)), np.zeros((6, 6)), np.zeros((4, 3, 3)),
        np.zeros((3, 3)), np.zeros(nj), np.zeros((5, 6)), np.zeros((5, 5)),
        np.zeros((5, 5)), np.zeros(5), np.zeros(5), np.zeros((4, 13)), np.zeros(13),
        np.zeros((3, 5)),
    )  # fmt: skip


class CompiledModel(NamedTuple):
    """The arrays the compiled functions read. nj = Pinocchio's joint count (joint 0 = universe).

    parent (nj,) int; joint_type (nj,) int (PLANAR / REVOLUTE); axis (nj, 3) revolute axes in the
    joint frame; R_place (nj, 3, 3), p_place (nj, 3) joint placements in the parent's frame;
    idx_v (nj,) int, first velocity index; mass (nj,) [kg]; lever (nj, 3) [m] centre of mass in
    the joint frame; I_com (nj, 3, 3) [kg·m²] rotational inertia about it; arm_joint (3,) int:
    the joints that carry θ1, θ2, θ3; gravity_mps2; massless (nj,) bool: bodies with zero mass
    and inertia; inert (nj,) bool: joints whose body and every descendant are massless (the
    wheels): they add nothing to M̄, C̄, Ḡ (their rows of M and of the RNEA are zero), so every
    pass skips them.

    The reduced coordinates q̇1 (the columns of `DuctRobot.S_v`, the constant map q̇1 → Pinocchio
    velocity), each moving one joint that is not inert: column c's motion subspace is
    S̄_c = Σ_r col_weights[c, r] S[col_rows[c, r]] (col_rows (5, 3) int, −1 past the last; the
    weights are S_v's entries), and joint i moves columns col_start[i] … col_start[i] +
    col_count[i] − 1 (nj,) int. The passes run on these five columns directly: S̄ᵀ M S̄ = M̄ and
    S̄ᵀ(…) = τ̄ with no (nv, nv) M and no projection. work_…: scratch.
    """

    parent: np.ndarray
    joint_type: np.ndarray
    axis: np.ndarray
    R_place: np.ndarray
    p_place: np.ndarray
    idx_v: np.ndarray
    mass: np.ndarray
    lever: np.ndarray
    I_com: np.ndarray
    arm_joint: np.ndarray
    gravity_mps2: float
    massless: np.ndarray
    inert: np.ndarray
    col_rows: np.ndarray
    col_weights: np.ndarray
    col_start: np.ndarray
    col_count: np.ndarray
    # Scratch arrays the compiled functions reuse (allocating them per call would cost as much
    # as the arithmetic); not for concurrent use, like `pinocchio.Data`. Fields of the model
    # itself, not a nested tuple: taking a tuple out of a tuple takes a reference to each of
    # its arrays (see the module docstring).
    work_R: np.ndarray  # (nj, 3, 3)
    work_p: np.ndarray  # (nj, 3)
    work_S: np.ndarray  # (nv, 6)
    work_inertia: np.ndarray  # (nj, 13): m, h (3), Ī (9)
    work_composite: np.ndarray  # (nj, 13)
    work_vel: np.ndarray  # (nj, 6)
    work_vel_ref: np.ndarray
    work_acc: np.ndarray
    work_force: np.ndarray
    work_six: np.ndarray  # (6, 6): six 6-vectors
    work_three: np.ndarray  # (4, 3, 3): four 3 × 3 matrices
    work_vec3: np.ndarray  # (3, 3): three 3-vectors
    work_angle: np.ndarray  # (nj,)
    work_S_bar: np.ndarray  # (5, 6): the reduced coordinates' motion subspaces
    work_M_bar: np.ndarray  # (5, 5)
    work_L: np.ndarray  # (5, 5)
    work_tau_bar: np.ndarray  # (5,)
    work_zero5: np.ndarray  # (5,), never written
    work_rk4: np.ndarray  # (4, 13): the plant period's RK4 stages (bridge.plant_compiled)
    work_stage: np.ndarray  # (13,): a stage's state
    work_d: np.ndarray  # (3, 5): d̄ at a step's start, middle and end


def compiled_model(robot) -> CompiledModel:
    """The `CompiledModel` of a `DuctRobot`'s Pinocchio model, with its current inertias (call
    again after `set_inertial_uncertainty`). Raises UnsupportedModel for other joint types."""
    model = robot.model
    nj = model.njoints
    parent = np.zeros(nj, dtype=np.int64)
    joint_type = np.full(nj, -1, dtype=np.int64)
    axis = np.zeros((nj, 3))
    R_place = np.tile(np.eye(3), (nj, 1, 1))
    p_place = np.zeros((nj, 3))
    idx_v = np.zeros(nj, dtype=np.int64)
    mass = np.zeros(nj)
    lever = np.zeros((nj, 3))
    I_com = np.zeros((nj, 3, 3))
    for i in range(1, nj):
        joint = model.joints[i]
        name = joint.shortname()
        if name == "JointModelPlanar":
            joint_type[i] = PLANAR
            if model.parents[i] != 0:
                raise UnsupportedModel("the planar joint must be the root")
        elif name in ("JointModelRX", "JointModelRY", "JointModelRZ") or name in (
            "JointModelRUBX",
            "JointModelRUBY",
            "JointModelRUBZ",
        ):
            joint_type[i] = REVOLUTE
            axis[i] = _AXES[name[-1]]
        else:
            raise UnsupportedModel(f"joint {model.names[i]!r} is a {name}, not supported")
        if model.parents[i] >= i:
            raise UnsupportedModel("joints must be ordered parents first")
        parent[i] = model.parents[i]
        placement = model.jointPlacements[i]
        R_place[i], p_place[i] = placement.rotation, placement.translation
        idx_v[i] = joint.idx_v
        inertia = model.inertias[i]
        mass[i], lever[i], I_com[i] = inertia.mass, inertia.lever, inertia.inertia
    massless = (mass == 0.0) & np.all(I_com == 0.0, axis=(1, 2)) & np.all(lever == 0.0, axis=1)
    inert = massless.copy()
    for i in range(nj - 1, 0, -1):  # children come after their parents
        if not inert[i]:
            inert[parent[i]] = False
    inert[0] = False
    arm_joint = np.array(
        [model.getJointId(n) for n in ("arm_joint1", "arm_joint2", "arm_joint3")], dtype=np.int64
    )
    S_v = np.ascontiguousarray(robot.S_v)
    col_rows, col_weights, col_start, col_count = _reduced_columns(
        S_v, idx_v, joint_type, inert, [model.names[i] for i in range(nj)]
    )
    return CompiledModel(
        parent, joint_type, axis, R_place, p_place, idx_v, mass, lever, I_com,
        arm_joint, float(-model.gravity.linear[2]), massless, inert,
        col_rows, col_weights, col_start, col_count, *_workspace(nj, model.nv),
    )  # fmt: skip


def _reduced_columns(S_v, idx_v, joint_type, inert, names):
    """(col_rows, col_weights, col_start, col_count) of `CompiledModel` from S_v (nv, 5).
    Raises UnsupportedModel unless every column moves exactly one joint that is not inert and
    each joint's columns are consecutive."""
    nj, n_cols = len(idx_v), S_v.shape[1]
    col_rows = np.full((n_cols, 3), -1, dtype=np.int64)
    col_weights = np.zeros((n_cols, 3))
    col_joint = np.full(n_cols, -1, dtype=np.int64)
    for c in range(n_cols):
        for i in range(1, nj):
            width = 3 if joint_type[i] == PLANAR else 1
            rows = [k for k in range(idx_v[i], idx_v[i] + width) if S_v[k, c] != 0.0]
            if not rows or inert[i]:
                continue
            if col_joint[c] != -1:
                raise UnsupportedModel(f"reduced coordinate {c} moves two joints")
            col_joint[c] = i
            col_rows[c, : len(rows)] = rows
            col_weights[c, : len(rows)] = S_v[rows, c]
        if col_joint[c] == -1:
            raise UnsupportedModel(f"reduced coordinate {c} moves no joint with mass")
    col_start = np.zeros(nj, dtype=np.int64)
    col_count = np.zeros(nj, dtype=np.int64)
    for i in range(1, nj):
        cols = np.flatnonzero(col_joint == i)
        if len(cols) and not np.array_equal(cols, np.arange(cols[0], cols[0] + len(cols))):
            raise UnsupportedModel(f"the reduced coordinates of {names[i]!r} are not consecutive")
        col_start[i], col_count[i] = (cols[0], len(cols)) if len(cols) else (0, 0)
    return col_rows, col_weights, col_start, col_count


# ------------------------------------------------------------------------------- spatial algebra


# Rows are passed as (2-D array, row index), never as row views (see the module docstring).


@njit(cache=True, inline="always")
def _inertia_times(J, j, x, xi, out, oi):
    """out[oi] = I x[xi] for the spatial inertia J[j] = (m, h, Ī) (13,) and a motion (v, ω):
    (m v − h × ω, h × v + Ī ω) — [[m E, −[h]×], [[h]×, Ī]] x in half a 6 × 6 product's work."""
    m, hx, hy, hz = J[j, 0], J[j, 1], J[j, 2], J[j, 3]
    vx, vy, vz, wx, wy, wz = x[xi, 0], x[xi, 1], x[xi, 2], x[xi, 3], x[xi, 4], x[xi, 5]
    out[oi, 0] = m * vx - (hy * wz - hz * wy)
    out[oi, 1] = m * vy - (hz * wx - hx * wz)
    out[oi, 2] = m * vz - (hx * wy - hy * wx)
    out[oi, 3] = (hy * vz - hz * vy) + (J[j, 4] * wx + J[j, 5] * wy + J[j, 6] * wz)
    out[oi, 4] = (hz * vx - hx * vz) + (J[j, 7] * wx + J[j, 8] * wy + J[j, 9] * wz)
    out[oi, 5] = (hx * vy - hy * vx) + (J[j, 10] * wx + J[j, 11] * wy + J[j, 12] * wz)


@njit(cache=True, inline="always")
def _dot6(a, ai, b, bi):
    """a[ai] · b[bi] (6-vectors)."""
    return (
        a[ai, 0] * b[bi, 0] + a[ai, 1] * b[bi, 1] + a[ai, 2] * b[bi, 2]
        + a[ai, 3] * b[bi, 3] + a[ai, 4] * b[bi, 4] + a[ai, 5] * b[bi, 5]
    )  # fmt: skip


@njit(cache=True, inline="always")
def _motion_cross(m1, i1, m2, i2, out, oi):
    """out[oi] = m1[i1] × m2[i2] for motions (v, w): (w1 × v2 + v1 × w2, w1 × w2)."""
    v1x, v1y, v1z, w1x, w1y, w1z = m1[i1, 0], m1[i1, 1], m1[i1, 2], m1[i1, 3], m1[i1, 4], m1[i1, 5]
    v2x, v2y, v2z, w2x, w2y, w2z = m2[i2, 0], m2[i2, 1], m2[i2, 2], m2[i2, 3], m2[i2, 4], m2[i2, 5]
    out[oi, 0] = (w1y * v2z - w1z * v2y) + (v1y * w2z - v1z * w2y)
    out[oi, 1] = (w1z * v2x - w1x * v2z) + (v1z * w2x - v1x * w2z)
    out[oi, 2] = (w1x * v2y - w1y * v2x) + (v1x * w2y - v1y * w2x)
    out[oi, 3] = w1y * w2z - w1z * w2y
    out[oi, 4] = w1z * w2x - w1x * w2z
    out[oi, 5] = w1x * w2y - w1y * w2x


@njit(cache=True, inline="always")
def _force_cross(m, mi, f, fi, out, oi):
    """out[oi] = m[mi] ×* f[fi] for a motion (v, w) and a force (f, n): (w × f, w × n + v × f)."""
    vx, vy, vz, wx, wy, wz = m[mi, 0], m[mi, 1], m[mi, 2], m[mi, 3], m[mi, 4], m[mi, 5]
    fx, fy, fz, nx, ny, nz = f[fi, 0], f[fi, 1], f[fi, 2], f[fi, 3], f[fi, 4], f[fi, 5]
    out[oi, 0] = wy * fz - wz * fy
    out[oi, 1] = wz * fx - wx * fz
    out[oi, 2] = wx * fy - wy * fx
    out[oi, 3] = (wy * nz - wz * ny) + (vy * fz - vz * fy)
    out[oi, 4] = (wz * nx - wx * nz) + (vz * fx - vx * fz)
    out[oi, 5] = (wx * ny - wy * nx) + (vx * fy - vy * fx)


@njit(cache=True, inline="always")
def kinematics(model, x_m, y_m, cos_theta, sin_theta, arm_rad):
    """World placements and joint subspaces at the configuration (wheel angles zero).

    Returns R (nj, 3, 3), p (nj, 3) (T_world_joint), S̄ (5, 6) the motion subspaces of the reduced
    coordinates q̇1 in the world frame (row c for q̇1[c]: S_v's column c through the joints'
    subspaces), I (nj, 13) spatial inertias in the world at its origin, each as (m, h, Ī) — mass,
    first moment m c, rotational inertia about the origin (3 × 3, row-major).
    Written in scalar loops: NumPy operations on 3-vectors allocate, and would cost more here
    than the arithmetic.
    """
    parent, joint_type, axis = model.parent, model.joint_type, model.axis
    R_place, p_place, lever, I_com = model.R_place, model.p_place, model.lever, model.I_com
    inert, massless, idx_v, mass = model.inert, model.massless, model.idx_v, model.mass
    col_rows, col_weights, arm_joint = model.col_rows, model.col_weights, model.arm_joint
    nj = parent.shape[0]
    # The workspace's arrays: entries this function never writes stay zero (the model's
    # structure is fixed), the rest it overwrites on every call.
    angle = model.work_angle
    for k in range(3):
        angle[arm_joint[k]] = arm_rad[k]
    R, p, S, inertia = model.work_R, model.work_p, model.work_S, model.work_inertia
    R[0, 0, 0] = R[0, 1, 1] = R[0, 2, 2] = 1.0
    three, vec3 = model.work_three, model.work_vec3
    Rj, Rl, RI, Ic = three[0], three[1], three[2], three[3]
    pj, pl, c = vec3[0], vec3[1], vec3[2]
    for i in range(1, nj):
        if inert[i]:
            continue
        if joint_type[i] == PLANAR:
            Rj[0, 0], Rj[0, 1], Rj[0, 2] = cos_theta, -sin_theta, 0.0
            Rj[1, 0], Rj[1, 1], Rj[1, 2] = sin_theta, cos_theta, 0.0
            Rj[2, 0], Rj[2, 1], Rj[2, 2] = 0.0, 0.0, 1.0
            pj[0], pj[1], pj[2] = x_m, y_m, 0.0
        else:  # Rodrigues about a unit axis
            co, si = np.cos(angle[i]), np.sin(angle[i])
            ax, ay, az = axis[i, 0], axis[i, 1], axis[i, 2]
            t = 1.0 - co
            Rj[0, 0], Rj[0, 1], Rj[0, 2] = (
                co + ax * ax * t,
                ax * ay * t - az * si,
                ax * az * t + ay * si,
            )
            Rj[1, 0], Rj[1, 1], Rj[1, 2] = (
                ay * ax * t + az * si,
                co + ay * ay * t,
                ay * az * t - ax * si,
            )
            Rj[2, 0], Rj[2, 1], Rj[2, 2] = (
                az * ax * t - ay * si,
                az * ay * t + ax * si,
                co + az * az * t,
            )
            pj[0] = pj[1] = pj[2] = 0.0
        # T_world_i = T_world_parent · placement · joint(q)
        a = parent[i]
        for r in range(3):
            for col in range(3):
                Rl[r, col] = (
                    R_place[i, r, 0] * Rj[0, col]
                    + R_place[i, r, 1] * Rj[1, col]
                    + R_place[i, r, 2] * Rj[2, col]
                )
            pl[r] = p_place[i, r] + (
                R_place[i, r, 0] * pj[0] + R_place[i, r, 1] * pj[1] + R_place[i, r, 2] * pj[2]
            )
        for r in range(3):
            for col in range(3):
                R[i, r, col] = (
                    R[a, r, 0] * Rl[0, col] + R[a, r, 1] * Rl[1, col] + R[a, r, 2] * Rl[2, col]
                )
            p[i, r] = p[a, r] + (R[a, r, 0] * pl[0] + R[a, r, 1] * pl[1] + R[a, r, 2] * pl[2])
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        k = idx_v[i]
        if joint_type[i] == PLANAR:
            for r in range(3):  # vₓ, v_y along the platform's axes
                S[k, r] = R[i, r, 0]
                S[k + 1, r] = R[i, r, 1]
            wx, wy, wz = R[i, 0, 2], R[i, 1, 2], R[i, 2, 2]  # ω about the platform's z
            k_rot = k + 2
        else:
            wx = R[i, 0, 0] * axis[i, 0] + R[i, 0, 1] * axis[i, 1] + R[i, 0, 2] * axis[i, 2]
            wy = R[i, 1, 0] * axis[i, 0] + R[i, 1, 1] * axis[i, 1] + R[i, 1, 2] * axis[i, 2]
            wz = R[i, 2, 0] * axis[i, 0] + R[i, 2, 1] * axis[i, 1] + R[i, 2, 2] * axis[i, 2]
            k_rot = k
        S[k_rot, 0] = py * wz - pz * wy  # (p × ω, ω)
        S[k_rot, 1] = pz * wx - px * wz
        S[k_rot, 2] = px * wy - py * wx
        S[k_rot, 3], S[k_rot, 4], S[k_rot, 5] = wx, wy, wz
        if massless[i]:
            continue
        m = mass[i]  # centre of mass c and I_c in the world
        for r in range(3):
            c[r] = p[i, r] + (
                R[i, r, 0] * lever[i, 0] + R[i, r, 1] * lever[i, 1] + R[i, r, 2] * lever[i, 2]
            )
            for col in range(3):
                RI[r, col] = (
                    R[i, r, 0] * I_com[i, 0, col]
                    + R[i, r, 1] * I_com[i, 1, col]
                    + R[i, r, 2] * I_com[i, 2, col]
                )
        for r in range(3):
            for col in range(3):
                Ic[r, col] = (
                    RI[r, 0] * R[i, col, 0] + RI[r, 1] * R[i, col, 1] + RI[r, 2] * R[i, col, 2]
                )
        # spatial inertia at the world origin, as (m, h = m c, Ī = I_c − m [c]×[c]×):
        # [[m E, −[h]×], [[h]×, Ī]] (`_inertia_times`); −m [c]×[c]× = m (|c|² E − c cᵀ)
        inertia[i, 0] = m
        inertia[i, 1], inertia[i, 2], inertia[i, 3] = m * c[0], m * c[1], m * c[2]
        c2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
        for r in range(3):
            for col in range(3):
                inertia[i, 4 + 3 * r + col] = Ic[r, col] + m * (
                    (c2 if r == col else 0.0) - c[r] * c[col]
                )
    S_bar = model.work_S_bar  # the reduced coordinates' subspaces: S_v's columns through S
    for column in range(S_bar.shape[0]):
        for r in range(6):
            acc = 0.0
            for j in range(3):
                k = col_rows[column, j]
                if k < 0:
                    break
                acc += col_weights[column, j] * S[k, r]
            S_bar[column, r] = acc
    return R, p, S_bar, inertia


@njit(cache=True, inline="always")
def mass_matrix(model, S_bar, inertia):
    """M̄ = S_vᵀ M S_v (5, 5), by the composite-rigid-body algorithm on the reduced coordinates'
    subspaces S̄ (5, 6): M̄[c, d] = S̄_dᵀ I^c_i S̄_c for column c of joint i and d of i or an
    ancestor of it (zero otherwise), I^c_i the composite inertia of i's subtree."""
    parent, inert = model.parent, model.inert
    col_start, col_count = model.col_start, model.col_count
    nj = parent.shape[0]
    composite, M_bar, F = model.work_composite, model.work_M_bar, model.work_six
    for i in range(1, nj):
        if not inert[i]:
            for r in range(13):
                composite[i, r] = inertia[i, r]
    for i in range(nj - 1, 0, -1):
        a = parent[i]
        if a > 0 and not inert[i]:
            for r in range(13):
                composite[a, r] += composite[i, r]
    for r in range(5):  # columns of unrelated joints (no ancestor relation) stay zero
        for col in range(5):
            M_bar[r, col] = 0.0
    for i in range(1, nj):
        if inert[i]:
            continue
        for c in range(col_start[i], col_start[i] + col_count[i]):
            _inertia_times(composite, i, S_bar, c, F, 0)
            j = i
            while j > 0:
                for d in range(col_start[j], col_start[j] + col_count[j]):
                    value = _dot6(S_bar, d, F, 0)
                    M_bar[d, c] = value
                    M_bar[c, d] = value
                j = parent[j]
    return M_bar


@njit(cache=True, inline="always")
def rnea(model, S_bar, inertia, dq1, dq1_ref, ddq1_ref, gravity):
    """S_vᵀ (M S_v ddq1_ref + C(q, S_v dq1) S_v dq1_ref (+ G if gravity)) (5,) into the
    workspace's tau_bar: one recursive Newton–Euler pass on the reduced coordinates' subspaces
    S̄ (5, 6), with the Coriolis factorisation of the module docstring (Ṡ̄ = v × S̄, S_v being
    constant). dq1_ref = dq1, ddq1_ref = 0, gravity: S_vᵀ nonLinearEffects; all zero, gravity:
    Ḡ. Scalar loops (see `kinematics`)."""
    parent, inert, massless = model.parent, model.inert, model.massless
    col_start, col_count = model.col_start, model.col_count
    nj = parent.shape[0]
    vel, vel_ref = model.work_vel, model.work_vel_ref  # row 0 stays zero
    acc, force = model.work_acc, model.work_force
    acc[0, 2] = model.gravity_mps2 if gravity else 0.0  # a₀ = −g: gravity as the world's lift
    six = model.work_six  # rows: 1 S̄ q̇r of this joint, 2 a temporary, 3 I u, 4 I v, 5 f
    for i in range(1, nj):
        if inert[i]:
            continue
        a = parent[i]
        for r in range(6):
            six[1, r] = 0.0
            vel[i, r] = vel[a, r]
            acc[i, r] = acc[a, r]
        for c in range(col_start[i], col_start[i] + col_count[i]):
            for r in range(6):
                s = S_bar[c, r]
                vel[i, r] += s * dq1[c]
                six[1, r] += s * dq1_ref[c]
                acc[i, r] += s * ddq1_ref[c]
        for r in range(6):
            vel_ref[i, r] = vel_ref[a, r] + six[1, r]
        _motion_cross(vel, i, six, 1, six, 2)  # Ṡ̄ q̇r with Ṡ̄ = v × S̄
        for r in range(6):
            acc[i, r] += six[2, r]
        if massless[i]:
            for r in range(6):  # no force of its own
                force[i, r] = 0.0
            continue
        _inertia_times(inertia, i, acc, i, six, 5)
        _inertia_times(inertia, i, vel_ref, i, six, 3)
        _inertia_times(inertia, i, vel, i, six, 4)
        _force_cross(vel, i, six, 3, six, 2)
        for r in range(6):
            six[5, r] += 0.5 * six[2, r]
        _force_cross(vel_ref, i, six, 4, six, 2)
        for r in range(6):
            six[5, r] += 0.5 * six[2, r]
        _motion_cross(vel, i, vel_ref, i, six, 2)
        _inertia_times(inertia, i, six, 2, six, 3)
        for r in range(6):
            force[i, r] = six[5, r] - 0.5 * six[3, r]
    tau_bar = model.work_tau_bar
    for i in range(nj - 1, 0, -1):
        if inert[i]:
            continue
        for c in range(col_start[i], col_start[i] + col_count[i]):
            tau_bar[c] = _dot6(S_bar, c, force, i)
        a = parent[i]
        if a > 0:
            for r in range(6):
                force[a, r] += force[i, r]
    return tau_bar


@njit(cache=True, inline="always")
def factor_in_place(A, L):
    """L (lower triangle) with L Lᵀ = A, returning nothing (so functions compiled without
    reference counting can inline it). Raises ValueError if A is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if d <= 0.0:
            raise ValueError("matrix not positive definite")
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]


@njit(cache=True, inline="always")
def _solve_factored(L, x):
    """x ← A⁻¹ x in place, L Lᵀ = A from `factor_in_place`."""
    n = L.shape[0]
    for i in range(n):  # L y = x, y in x
        s = x[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):  # Lᵀ x = y
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@njit(cache=True, _nrt=False)
def reduced_terms_into(model, q, dq1, dq1_ref, ddq1_ref, M_bar_out, term_out):
    """M̄ (5, 5) into M_bar_out and M̄ ddq1_ref + C̄ dq1_ref + Ḡ (5,) into term_out at q (6,),
    q̇1 (5,) — eq. (5) and the model term of the control law's eq. (8); one CRBA and one RNEA
    pass. Returns nothing; compiled without reference counting, like `forward_dynamics`."""
    _, _, S_bar, inertia = kinematics(model, q[0], q[1], np.cos(q[2]), np.sin(q[2]), q[3:6])
    M_bar = mass_matrix(model, S_bar, inertia)
    for r in range(5):
        for c in range(5):
            M_bar_out[r, c] = M_bar[r, c]
    term = rnea(model, S_bar, inertia, dq1, dq1_ref, ddq1_ref, True)
    for c in range(5):
        term_out[c] = term[c]


@njit(cache=True)
def reduced_terms(model, q, dq1, dq1_ref, ddq1_ref):
    """`reduced_terms_into` as fresh arrays: (M̄ (5, 5), M̄ ddq1_ref + C̄ dq1_ref + Ḡ (5,))."""
    M_bar, term = np.empty((5, 5)), np.empty(5)
    reduced_terms_into(model, q, dq1, dq1_ref, ddq1_ref, M_bar, term)
    return M_bar, term


@njit(cache=True, inline="always", _nrt=False)
def forward_dynamics(model, x_m, y_m, cos_theta, sin_theta, arm_rad, dq1, tau_Nm, out):
    """q̈1 (5,) into out (returns nothing), solving M̄ q̈1 = τ − C̄ q̇1 − Ḡ (eq. 5, B̄ = I); τ the
    total generalised force (out may be tau_Nm). Raises ValueError if M̄ is not positive definite.

    Compiled without reference counting and allocating nothing (see the module docstring)."""
    _, _, S_bar, inertia = kinematics(model, x_m, y_m, cos_theta, sin_theta, arm_rad)
    M_bar = mass_matrix(model, S_bar, inertia)
    h = rnea(model, S_bar, inertia, dq1, dq1, model.work_zero5, True)
    for c in range(5):
        out[c] = tau_Nm[c] - h[c]
    factor_in_place(M_bar, model.work_L)
    _solve_factored(model.work_L, out)
