"""Elastic roots of a rod network's arms, calibrated by one linear 3D FEM of the body.

The rod network clamps each arm at its root on a held base; the real base is silicone too,
so an arm loaded at its tip also turns (and a little moves) where it enters the base.  A
rotational spring at each root (``RodModel.joint_compliance``, rad per N m, in series with
the clamp) carries that.  Calibration: the body (the union of its arms and base, as
:func:`magflex.robots.fabricate.body_outline` draws it) with its spheres is meshed in 3D and
clamped on its back face (x = x_min, the base's); a unit in-plane torque on each arm's
outermost particle (at s from the root) moves it sideways by u_FEM; the rod network with
rigid roots by u_rod; a root compliance c adds c s to it, so c = (u_FEM - u_rod)/s (floored
at 0).  The arms' own sections were calibrated against
a clamped 3D strip already, so c is the base's share.  Cross-couplings between the arms
through the base are not represented.  Cached per body geometry (:func:`joints_key`) in
memory and on disk (:mod:`magflex.io.cache`, kind ``joints``; ``MAGFLEX_CACHE_DIR=off``
disables it; a record on disk is read through :func:`preload_joints`); ``magflex robot``
also keeps it in the output folder's ``calibration.json``.
"""
from __future__ import annotations

import hashlib

import numpy as np

from ...errors import MagflexInputError
from ...io import cache as diskcache

_CACHE: dict = {}


def joints_key(net) -> str:
    rows = [(a.length, a.width, a.thickness, round(a.angle, 12), tuple(np.round(a.root, 15)),
             a.n_elements, tuple(np.round(a.particles.positions.ravel(), 15)))
            for a in net.arms]
    base = None if net.base is None else tuple(np.round(net.base.ravel(), 15))
    mat = net.mat.describe() if hasattr(net.mat, "describe") else repr(net.mat)
    return hashlib.sha256(repr((rows, base, mat, net.calibration_keys)).encode()).hexdigest()[:20]


def export_joints(key):
    return None if key not in _CACHE else {"joints_key": key, **_CACHE[key]}


def preload_joints(record):
    if isinstance(record, dict) and "joints_key" in record:
        _CACHE[record["joints_key"]] = {"compliance": [float(c) for c in record["compliance"]],
                                        "info": dict(record.get("info", {}))}


def mirror_pairs(arms, tol=1e-12):
    """Index pairs (i, j) of arms that are mirror images of each other about y = 0."""
    out, used = [], set()
    for i, a in enumerate(arms):
        for j in range(i + 1, len(arms)):
            b = arms[j]
            if i in used or j in used or len(a.particles) != len(b.particles):
                continue
            same = (abs(a.length - b.length) <= tol * a.length and abs(a.width - b.width) <= tol * a.width
                    and abs(a.angle + b.angle) <= 1e-12 and np.allclose(a.root * [1, -1], b.root,
                                                                        atol=tol * a.length, rtol=0)
                    and np.allclose(a.particles.positions * [1, -1, 1], b.particles.positions,
                                    atol=tol * a.length, rtol=0))
            if same:
                out.append((i, j))
                used |= {i, j}
    return out


def calibrate_joints(net):
    """(compliances (arms,), key, info) for a network (module docstring)."""
    key = joints_key(net)
    if key not in _CACHE:
        diskcache.load_into("joints", key, "joints_key", preload_joints, _CACHE)
    if key not in _CACHE:
        _CACHE[key] = _calibrate(net)
        diskcache.save("joints", key, export_joints(key))
    rec = _CACHE[key]
    return rec["compliance"], key, rec["info"]


def _calibrate(net):
    import time

    from threadpoolctl import threadpool_limits

    from ...robots.fabricate import body_outline
    from ..fem import FEMMechanics, Outline

    t0 = time.perf_counter()

    class _Body:                       # what body_outline reads
        arms, base = net.arms, net.base

    try:
        fem = FEMMechanics(Outline(body_outline(_Body), max(a.thickness for a in net.arms)),
                           net.particles, material=net.mat, dim=3, bc="clamped")
    except MagflexInputError as exc:
        raise MagflexInputError(f"{exc}; joints='calibrated' meshes the whole body in 3D: for a body "
                                "that cannot be meshed use joints='rigid'") from None
    N = len(net.particles)
    with threadpool_limits(1):
        _, K = fem.internal(fem.q0)
        _, Kr = net.elastic(net.q0)
        c, th_f, th_r = [], [], []
        for k, arm in enumerate(net.arms):
            ps = net._p_slices[k]
            s_body = [float(np.hypot(*(x[:2] - arm.root))) for x in net.particles.positions[ps]]
            i = ps.start + int(np.argmax(s_body))
            T = np.zeros((N, 3))
            T[i, 2] = 1.0
            # the particle's sideways motion (along the arm's normal) per unit torque: a root
            # compliance c adds c s_i to it (s_i: the particle's distance from the root).  Its
            # motion, not its rotation: a sphere turned directly also turns in the matrix
            # around it (the rotlet), which the rod's sections do not carry
            nrm = np.array([-np.sin(arm.angle), np.cos(arm.angle), 0.0])
            dq = np.linalg.solve(K, fem.generalized_load(fem.q0, np.zeros((N, 3)), T))
            uf = float(nrm @ (fem.particle_jacobian(fem.q0) @ dq).reshape(N, 3)[i])
            qr = np.linalg.solve(Kr, net.generalized_load(net.q0, np.zeros((N, 3)), T))
            ur = float(nrm @ (net.particle_jacobian(net.q0) @ qr).reshape(N, 3)[i])
            th_f.append(uf)
            th_r.append(ur)
            c.append(max((uf - ur) / max(s_body[i - ps.start], 1e-300), 0.0))
    # mirror-image arms (about y = 0) get the mean of their two values: the continuum has
    # the symmetry, the unstructured mesh breaks it at its discretisation level (1.4% for
    # the gripper's jaws), which would break the body's symmetry
    for i, j in mirror_pairs(net.arms):
        c[i] = c[j] = 0.5 * (c[i] + c[j])
    info = {"method": "fem3d body", "ndof_3d": int(fem.fes.ndof), "sideways_fem_m_per_Nm": th_f,
            "sideways_rigid_root_m_per_Nm": th_r, "time_s": time.perf_counter() - t0}
    return {"compliance": c, "info": info}
