"""The robot's reduced dynamics (eq. 5) compiled with Numba, for the loops that need speed.

Pinocchio stays the reference: `DuctRobot` computes everything through it, and the tests check
this module against it (M̄, C̄ q̇r, Ḡ, q̈1 to ≈ 1e-12 at random states). What this module adds is
the same algorithms — the composite-rigid-body algorithm for M and a recursive Newton–Euler pass
for the rest — as Numba functions that other compiled code (the control law, the plant's RK4,
the batch headless loop) calls without going back to Python: a Pinocchio call from Python costs
more in call overhead than the computation does compiled (q̈1: ≈ 2.8 µs compiled against ≈ 9 µs
through Pinocchio's Python binding here). The passes (`kinematics`, `mass_matrix`, `rnea`) and
`forward_dynamics` are inlined into their callers (`inline="always"`): passing the model's tuple
of arrays across a call costs ≈ 10–20 % here. Inlining everything (the helpers, the law and the
plant period into the headless loop) gained a little more and made the first compile take
≈ 170 s instead of ≈ 50 s: not worth it.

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

PLANAR, REVOLUTE = 0, 1
_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


class UnsupportedModel(ValueError):
    """The Pinocchio model has a joint type this module does not implement."""


class Workspace(NamedTuple):
    """Scratch arrays the compiled functions reuse (allocating them per call would cost as much
    as the arithmetic). One per `CompiledModel`: not for concurrent use, like `pinocchio.Data`."""

    R: np.ndarray  # (nj, 3, 3)
    p: np.ndarray  # (nj, 3)
    S: np.ndarray  # (nv, 6)
    inertia: np.ndarray  # (nj, 6, 6)
    composite: np.ndarray  # (nj, 6, 6)
    M: np.ndarray  # (nv, nv)
    vel: np.ndarray  # (nj, 6)
    vel_ref: np.ndarray
    acc: np.ndarray
    force: np.ndarray
    six: np.ndarray  # (6, 6): six 6-vectors
    three: np.ndarray  # (4, 3, 3): four 3 × 3 matrices
    vec3: np.ndarray  # (3, 3): three 3-vectors
    angle: np.ndarray  # (nj,)
    S_bar: np.ndarray  # (5, 6): the reduced coordinates' motion subspaces
    M_bar: np.ndarray  # (5, 5)
    L: np.ndarray  # (5, 5)
    tau_bar: np.ndarray  # (5,)
    rhs: np.ndarray  # (5,)
    zero5: np.ndarray  # (5,), never written


def _workspace(nj: int, nv: int) -> Workspace:
    return Workspace(
        np.zeros((nj, 3, 3)), np.zeros((nj, 3)), np.zeros((nv, 6)), np.zeros((nj, 6, 6)),
        np.zeros((nj, 6, 6)), np.zeros((nv, nv)), np.zeros((nj, 6)), np.zeros((nj, 6)),
        np.zeros((nj, 6)), np.zeros((nj, 6)), np.zeros((6, 6)), np.zeros((4, 3, 3)),
        np.zeros((3, 3)), np.zeros(nj), np.zeros((5, 6)), np.zeros((5, 5)),
        np.zeros((5, 5)), np.zeros(5), np.zeros(5), np.zeros(5),
    )  # fmt: skip


class CompiledModel(NamedTuple):
    """The arrays the compiled functions read. nj = Pinocchio's joint count (joint 0 = universe).

    parent (nj,) int; joint_type (nj,) int (PLANAR / REVOLUTE); axis (nj, 3) revolute axes in the
    joint frame; R_place (nj, 3, 3), p_place (nj, 3) joint placements in the parent's frame;
    idx_v (nj,) int, first velocity index; mass (nj,) [kg]; lever (nj, 3) [m] centre of mass in
    the joint frame; I_com (nj, 3, 3) [kg·m²] rotational inertia about it; S_v (nv, 5) the
    constant map q̇1 → Pinocchio velocity; arm_joint (3,) int: the joints that carry θ1, θ2, θ3;
    gravity_mps2; massless (nj,) bool: bodies with zero mass and inertia; inert (nj,) bool:
    joints whose body and every descendant are massless (the wheels): they add nothing to M̄, C̄,
    Ḡ (their rows of M and of the RNEA are zero), so every pass skips them.

    The reduced coordinates q̇1 (the columns of S_v), each moving one joint that is not inert:
    column c's motion subspace is S̄_c = Σ_r col_weights[c, r] S[col_rows[c, r]] (col_rows (5, 3)
    int, −1 past the last; the weights are S_v's entries), and joint i moves columns col_start[i]
    … col_start[i] + col_count[i] − 1 (nj,) int. The passes run on these five columns directly:
    S̄ᵀ M S̄ = M̄ and S̄ᵀ(…) = τ̄ with no (nv, nv) M and no projection. work: the `Workspace`.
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
    S_v: np.ndarray
    arm_joint: np.ndarray
    gravity_mps2: float
    massless: np.ndarray
    inert: np.ndarray
    col_rows: np.ndarray
    col_weights: np.ndarray
    col_start: np.ndarray
    col_count: np.ndarray
    work: Workspace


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
        S_v, arm_joint, float(-model.gravity.linear[2]), massless, inert,
        col_rows, col_weights, col_start, col_count, _workspace(nj, model.nv),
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


@njit(cache=True)
def _mat6_vec(A, x, out):
    for r in range(6):
        acc = 0.0
        for c in range(6):
            acc += A[r, c] * x[c]
        out[r] = acc


@njit(cache=True)
def _dot6(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3] + a[4] * b[4] + a[5] * b[5]


@njit(cache=True)
def _motion_cross(m1, m2, out):
    """m1 × m2 for motions (linear, angular): (w1 × v2 + v1 × w2, w1 × w2)."""
    v1x, v1y, v1z, w1x, w1y, w1z = m1[0], m1[1], m1[2], m1[3], m1[4], m1[5]
    v2x, v2y, v2z, w2x, w2y, w2z = m2[0], m2[1], m2[2], m2[3], m2[4], m2[5]
    out[0] = (w1y * v2z - w1z * v2y) + (v1y * w2z - v1z * w2y)
    out[1] = (w1z * v2x - w1x * v2z) + (v1z * w2x - v1x * w2z)
    out[2] = (w1x * v2y - w1y * v2x) + (v1x * w2y - v1y * w2x)
    out[3] = w1y * w2z - w1z * w2y
    out[4] = w1z * w2x - w1x * w2z
    out[5] = w1x * w2y - w1y * w2x


@njit(cache=True)
def _force_cross(m, f, out):
    """m ×* f for a motion m = (v, w) and a force f = (f, n): (w × f, w × n + v × f)."""
    vx, vy, vz, wx, wy, wz = m[0], m[1], m[2], m[3], m[4], m[5]
    fx, fy, fz, nx, ny, nz = f[0], f[1], f[2], f[3], f[4], f[5]
    out[0] = wy * fz - wz * fy
    out[1] = wz * fx - wx * fz
    out[2] = wx * fy - wy * fx
    out[3] = (wy * nz - wz * ny) + (vy * fz - vz * fy)
    out[4] = (wz * nx - wx * nz) + (vz * fx - vx * fz)
    out[5] = (wx * ny - wy * nx) + (vx * fy - vy * fx)


@njit(cache=True, inline="always")
def kinematics(model, x_m, y_m, cos_theta, sin_theta, arm_rad):
    """World placements and joint subspaces at the configuration (wheel angles zero).

    Returns R (nj, 3, 3), p (nj, 3) (T_world_joint), S̄ (5, 6) the motion subspaces of the reduced
    coordinates q̇1 in the world frame (row c for q̇1[c]: S_v's column c through the joints'
    subspaces), I (nj, 6, 6) spatial inertias in the world.
    Written in scalar loops: NumPy operations on 3-vectors allocate, and would cost more here
    than the arithmetic.
    """
    parent, joint_type, axis = model.parent, model.joint_type, model.axis
    R_place, p_place, lever, I_com = model.R_place, model.p_place, model.lever, model.I_com
    nj = parent.shape[0]
    # The workspace's arrays: entries this function never writes stay zero (the model's
    # structure is fixed), the rest it overwrites on every call.
    work = model.work
    angle = work.angle
    for k in range(3):
        angle[model.arm_joint[k]] = arm_rad[k]
    R, p, S, inertia = work.R, work.p, work.S, work.inertia
    R[0, 0, 0] = R[0, 1, 1] = R[0, 2, 2] = 1.0
    Rj, Rl, RI, Ic = work.three[0], work.three[1], work.three[2], work.three[3]
    pj, pl, c = work.vec3[0], work.vec3[1], work.vec3[2]
    for i in range(1, nj):
        if model.inert[i]:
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
        k = model.idx_v[i]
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
        if model.massless[i]:
            continue
        # spatial inertia at the world origin from m, c, I_c (world):
        # [[m E, −m [c]×], [m [c]×, I_c − m [c]×[c]×]]
        m = model.mass[i]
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
        cx, cy, cz = c[0], c[1], c[2]
        I6 = inertia[i]
        I6[0, 0] = I6[1, 1] = I6[2, 2] = m
        # −m [c]× (upper right) and m [c]× (lower left)
        I6[0, 4], I6[0, 5] = m * cz, -m * cy
        I6[1, 3], I6[1, 5] = -m * cz, m * cx
        I6[2, 3], I6[2, 4] = m * cy, -m * cx
        I6[4, 0], I6[5, 0] = m * cz, -m * cy
        I6[3, 1], I6[5, 1] = -m * cz, m * cx
        I6[3, 2], I6[4, 2] = m * cy, -m * cx
        # −m [c]×[c]× = m (|c|² E − c cᵀ)
        c2 = cx * cx + cy * cy + cz * cz
        for r in range(3):
            for col in range(3):
                I6[3 + r, 3 + col] = Ic[r, col] + m * ((c2 if r == col else 0.0) - c[r] * c[col])
    S_bar = work.S_bar  # the reduced coordinates' subspaces: S_v's columns through S
    for c in range(S_bar.shape[0]):
        for r in range(6):
            acc = 0.0
            for j in range(3):
                k = model.col_rows[c, j]
                if k < 0:
                    break
                acc += model.col_weights[c, j] * S[k, r]
            S_bar[c, r] = acc
    return R, p, S_bar, inertia


@njit(cache=True, inline="always")
def mass_matrix(model, S_bar, inertia):
    """M̄ = S_vᵀ M S_v (5, 5), by the composite-rigid-body algorithm on the reduced coordinates'
    subspaces S̄ (5, 6): M̄[c, d] = S̄_dᵀ I^c_i S̄_c for column c of joint i and d of i or an
    ancestor of it (zero otherwise), I^c_i the composite inertia of i's subtree."""
    parent = model.parent
    nj = parent.shape[0]
    composite = model.work.composite
    for i in range(1, nj):
        if not model.inert[i]:
            for r in range(6):
                for col in range(6):
                    composite[i, r, col] = inertia[i, r, col]
    for i in range(nj - 1, 0, -1):
        a = parent[i]
        if a > 0 and not model.inert[i]:
            for r in range(6):
                for col in range(6):
                    composite[a, r, col] += composite[i, r, col]
    M_bar = model.work.M_bar
    M_bar[:] = 0.0  # columns of unrelated joints (no ancestor relation) stay zero
    F = model.work.six[0]
    for i in range(1, nj):
        if model.inert[i]:
            continue
        c0 = model.col_start[i]
        for c in range(c0, c0 + model.col_count[i]):
            _mat6_vec(composite[i], S_bar[c], F)
            j = i
            while j > 0:
                d0 = model.col_start[j]
                for d in range(d0, d0 + model.col_count[j]):
                    value = _dot6(S_bar[d], F)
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
    parent = model.parent
    nj = parent.shape[0]
    work = model.work
    vel, vel_ref, acc, force = work.vel, work.vel_ref, work.acc, work.force  # row 0 stays zero
    acc[0, 2] = model.gravity_mps2 if gravity else 0.0  # a₀ = −g: gravity as the world's lift
    Svr, tmp, Iu, Iv, f = work.six[1], work.six[2], work.six[3], work.six[4], work.six[5]
    for i in range(1, nj):
        if model.inert[i]:
            continue
        a = parent[i]
        c0, n = model.col_start[i], model.col_count[i]
        for r in range(6):
            Svr[r] = 0.0
            vel[i, r] = vel[a, r]
            acc[i, r] = acc[a, r]
        for c in range(c0, c0 + n):
            for r in range(6):
                s = S_bar[c, r]
                vel[i, r] += s * dq1[c]
                Svr[r] += s * dq1_ref[c]
                acc[i, r] += s * ddq1_ref[c]
        for r in range(6):
            vel_ref[i, r] = vel_ref[a, r] + Svr[r]
        _motion_cross(vel[i], Svr, tmp)  # Ṡ̄ q̇r with Ṡ̄ = v × S̄
        for r in range(6):
            acc[i, r] += tmp[r]
        if model.massless[i]:
            for r in range(6):  # no force of its own
                force[i, r] = 0.0
            continue
        I6 = inertia[i]
        _mat6_vec(I6, acc[i], f)
        _mat6_vec(I6, vel_ref[i], Iu)
        _mat6_vec(I6, vel[i], Iv)
        _force_cross(vel[i], Iu, tmp)
        for r in range(6):
            f[r] += 0.5 * tmp[r]
        _force_cross(vel_ref[i], Iv, tmp)
        for r in range(6):
            f[r] += 0.5 * tmp[r]
        _motion_cross(vel[i], vel_ref[i], tmp)
        _mat6_vec(I6, tmp, Iu)
        for r in range(6):
            force[i, r] = f[r] - 0.5 * Iu[r]
    tau_bar = work.tau_bar
    for i in range(nj - 1, 0, -1):
        if model.inert[i]:
            continue
        c0 = model.col_start[i]
        for c in range(c0, c0 + model.col_count[i]):
            tau_bar[c] = _dot6(S_bar[c], force[i])
        a = parent[i]
        if a > 0:
            for r in range(6):
                force[a, r] += force[i, r]
    return tau_bar


@njit(cache=True)
def cholesky_factor(A, L):
    """L (in place, lower triangle) with L Lᵀ = A for a symmetric positive definite A (n, n), in
    loops (LAPACK through Numba costs more than the arithmetic at n = 5). Raises ValueError if A
    is not positive definite (a NaN passes on as NaN, for the caller's finiteness check)."""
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
    return L


@njit(cache=True)
def cholesky_solve(A, b, L, x):
    """x (in place) with A x = b for a symmetric positive definite A (n, n) (L: an (n, n)
    scratch array; b may be x). Raises ValueError if A is not positive definite (a singular mass
    matrix)."""
    n = A.shape[0]
    cholesky_factor(A, L)
    for i in range(n):  # L y = b, y in x
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):  # Lᵀ x = y
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x


@njit(cache=True)
def reduced_terms(model, q, dq1, dq1_ref, ddq1_ref):
    """(M̄ (5, 5), M̄ ddq1_ref + C̄ dq1_ref + Ḡ (5,)) at q (6,), q̇1 (5,) — eq. (5) and the
    model term of the control law's eq. (8); one CRBA and one RNEA pass. Fresh arrays."""
    _, _, S_bar, inertia = kinematics(model, q[0], q[1], np.cos(q[2]), np.sin(q[2]), q[3:6])
    M_bar = mass_matrix(model, S_bar, inertia).copy()
    return M_bar, rnea(model, S_bar, inertia, dq1, dq1_ref, ddq1_ref, True).copy()


@njit(cache=True, inline="always")
def forward_dynamics(model, x_m, y_m, cos_theta, sin_theta, arm_rad, dq1, tau_Nm, out):
    """q̈1 (5,) into out, solving M̄ q̈1 = τ − C̄ q̇1 − Ḡ (eq. 5, B̄ = I); τ the total generalised
    force. Raises ValueError if M̄ is not positive definite."""
    _, _, S_bar, inertia = kinematics(model, x_m, y_m, cos_theta, sin_theta, arm_rad)
    M_bar = mass_matrix(model, S_bar, inertia)
    work = model.work
    h = rnea(model, S_bar, inertia, dq1, dq1, work.zero5, True)
    for c in range(5):
        out[c] = tau_Nm[c] - h[c]
    return cholesky_solve(M_bar, out, work.L, out)
