"""The rod's calibration against one linear 3D FEM solve of the same strip and particles
(``RodModel(local_compliance="fem")``): stiffening factors of EA and EI over the particles,
the neutral-axis shift of eccentric rows, and the local mobility of the particles on the
self-equilibrated in-plane load patterns.  See :mod:`magflex.mechanics.rod.model`.

Cached per :func:`calibration_key` in memory (``_FEM_CACHE``) and on disk
(:mod:`magflex.io.cache`, kind ``calibration``; ``MAGFLEX_CACHE_DIR=off`` disables it): a
record on disk is read through :func:`preload_calibration`, and equals what
:func:`export_calibration` gives for the computed calibration, bit for bit."""
from __future__ import annotations

import numpy as np

from ...errors import MagflexInputError
from ...io import cache as diskcache
from ...io.checkpoint import checkpoint
from .local import inplane_compliance, mirror_average, rigid_basis, stokes_mobility

_FEM_CACHE: dict = {}
_EIG_FLOOR = 0.01   # x the largest: floor of the calibrated local compliance's eigenvalues
_RIGID = 1e3  # stiffness multiplier over particles: iron is ~1e7 stiffer; 1e3 keeps conditioning
#              (the particle segments then add 0.1% compliance)


def _mirrored(rod) -> bool:
    """True when the rod's particles lie, on the whole, at y < 0: such a rod is calibrated
    as its mirror image (y -> -y) and the result mirrored back, so that a row and its mirror
    image (the two tails of a swimmer, the two jaws of a gripper) get exactly mirrored
    calibrations from one 3D solve (two separate meshes would differ by their discretisation
    and break the body's symmetry)."""
    y = rod.particles.positions[:, 1]
    first = y[np.abs(y) > 1e-12 * rod.w]
    return bool(first.size and first[np.argmax(np.abs(first))] < 0)


def _mirror_rod(rod):
    import copy

    m = copy.copy(rod)
    m.particles = rod.particles.moved(rod.particles.positions * np.array([1.0, -1.0, 1.0]))
    return m


def _mirror_result(out):
    """A calibration (fa, fb, M, info) of the mirror image, mirrored back: in-plane
    compliances flip their x-y couplings; end rotations under an axial force and axial
    motions under a torque change sign."""
    fa, fb, M, info = out
    info = dict(info)
    if M is not None:
        S = np.tile([1.0, -1.0], M.shape[0] // 2)
        M = M * np.outer(S, S)
    for k in ("end_response_3d", "end_response_rod"):
        if k in info:
            T, F = info[k]["T"], info[k]["Fx"]
            info[k] = {"T": [T[0], -T[1]], "Fx": [-F[0], F[1]]}
    info["mirrored"] = True
    return fa, fb, M, info


def calibration_key(rod, fa, fb, calibrate) -> str:
    """A digest of everything the calibration depends on: strip, law, discretisation,
    section factors, particles (positions relative to the length, rounded to 1e-12; a rod
    with its particles at y < 0 by its mirror image's)."""
    import hashlib

    if _mirrored(rod):
        rod = _mirror_rod(rod)
    p, mat = rod.particles, rod.mat
    key = (rod.L, rod.w, rod.t, mat.describe() if hasattr(mat, "describe") else (mat.C10, mat.C01),
           mat.nu, rod.ne, fa, fb, bool(calibrate),
           tuple(np.round(p.positions.ravel() / rod.L, 12)), tuple(np.round(p.radii / rod.L, 12)))
    return hashlib.sha256(repr(key).encode()).hexdigest()[:20]


def export_calibration(key) -> dict | None:
    """The cached calibration ``key`` as plain JSON types (None if not cached)."""
    if key not in _FEM_CACHE:
        return None
    fa, fb, M, info = _FEM_CACHE[key]
    return {"key": key, "EA_factor_used": fa, "EI_factor_used": fb,
            "M": None if M is None else np.asarray(M).tolist(), "info": info}


def preload_calibration(record) -> None:
    """Put a calibration exported by :func:`export_calibration` (e.g. read back from an
    output folder) into the cache: a rod with the same key uses it instead of a 3D solve."""
    if not isinstance(record, dict) or "key" not in record:
        return
    M = record.get("M")
    _FEM_CACHE[record["key"]] = (float(record["EA_factor_used"]), float(record["EI_factor_used"]),
                                 None if M is None else np.asarray(M, float), dict(record["info"]))


def fem_calibration(rod, fa, fb, calibrate):
    """The rod's FEM calibration (module docstring, ``local_compliance="fem"``): one linear
    3D FEM of the clamped strip gives (1, ``calibrate``) the stiffening factors of EI and EA
    over the particles that make the rod's end rotation under a torque, and its end
    displacement under an axial force, on the particle farthest from the clamp equal the 3D
    FEM's, and (2) the local mobility M of the particles on the self-equilibrated in-plane
    load patterns.  Returns (fa, fb, M or None, info)."""
    from threadpoolctl import threadpool_limits

    key = calibration_key(rod, fa, fb, calibrate)
    flip = _mirrored(rod)
    if key not in _FEM_CACHE:
        diskcache.load_into("calibration", key, "key", preload_calibration, _FEM_CACHE)
    if key not in _FEM_CACHE:
        # one BLAS thread: threaded reductions change the calibration by ~1e-7 from run to
        # run (the cached or resumed sweeps must be reproducible)
        with threadpool_limits(1):
            _FEM_CACHE[key] = _calibrate(_mirror_rod(rod) if flip else rod, fa, fb, calibrate)
        diskcache.save("calibration", key, export_calibration(key))
    out = _FEM_CACHE[key]
    return _mirror_result(out) if flip else out


def _calibrate(rod, fa, fb, calibrate):
    import time

    from scipy.optimize import brentq

    from ..fem import FEMMechanics, Strip
    from .model import RodModel

    p = rod.particles
    N = len(p.radii)
    X = p.positions[:, :2]
    mat = rod.mat
    t0 = time.perf_counter()
    try:
        fem = FEMMechanics(Strip(rod.L, rod.w, rod.t), p, material=mat, dim=3, bc="clamped")
    except MagflexInputError as exc:
        raise MagflexInputError(
            f"{exc}; local_compliance='fem' calibrates the rod with a 3D mesh of the strip: for "
            "a design that cannot be meshed use local_compliance='stokes'") from None
    _, K = fem.internal(fem.q0)
    checkpoint("calibration")
    info = {"method": "fem", "ndof_3d": int(fem.fes.ndof)}

    def bare(fa_, fb_, bc, zeta=0.0):
        r = RodModel(p, rod.L, rod.w, rod.t, material=mat, bc=bc, n_elements=rod.ne,
                     rigid_particles=(fa_, fb_), local_compliance="none", axial_law="linear")
        if zeta:
            r._set_neutral_axis(zeta)
        return r

    zeta = 0.0
    if calibrate:
        # end responses to a torque T and an axial force Fx on the particle farthest from
        # the clamp: rotation (rad / N m, rad / N) and axial displacement (m / N m, m / N)
        i = int(np.argmax(p.positions[:, 0]))
        loads = {"T": (np.zeros((N, 3)), np.zeros((N, 3))), "Fx": (np.zeros((N, 3)), np.zeros((N, 3)))}
        loads["T"][1][i, 2] = 1.0
        loads["Fx"][0][i, 0] = 1.0

        def fem_response(kind):
            # the observables come from the relaxed (nonlinear) 3D state at q: a central
            # difference at a displacement of 1e-3 R cancels the quadratic term, and at this
            # amplitude Newton's step tolerance (1e-10 R) is 1e-7 of the response (at 1e-5 R
            # it was 1e-5 of it, and ~3e-4 of the small coupled rotation under Fx: whether
            # Newton took one more step then varied between machines)
            dq = np.linalg.solve(K, fem.generalized_load(fem.q0, *loads[kind]))
            eps = 1e-3 / max(float(np.max(np.abs(dq))) / float(np.min(p.radii)), 1e-300)
            o = [fem.observables(s * eps * dq) for s in (1.0, -1.0)]
            obs = [np.array([np.radians(v["bending_angle"]), v["length_change"]]) for v in o]
            return (obs[0] - obs[1]) / (2.0 * eps)

        def rod_response(kind, fa_, fb_, zeta_=0.0):
            r = bare(fa_, fb_, "clamped", zeta_)
            _, Kr = r.internal(r.q0)
            qr = np.linalg.solve(Kr, r.generalized_load(r.q0, *loads[kind]))
            e = 1e-6 / max(float(np.max(np.abs(qr))) / r.L, 1e-300)
            o = r.observables(e * qr)
            return np.array([np.radians(o["bending_angle"]), o["strip_length_change"]]) / e

        def fit(target, f):
            """Factor in [1, _RIGID] whose rod response f equals target (monotone)."""
            lo, hi = f(1.0), f(_RIGID)
            if target >= lo:
                return 1.0
            if target <= hi:
                return _RIGID
            return float(np.exp(brentq(lambda u: f(np.exp(u)) - target, 0.0, np.log(_RIGID),
                                       xtol=1e-4)))

        T3, F3 = fem_response("T"), fem_response("Fx")
        # at linear order the end rotation under a torque (no axial force) depends on EI
        # about the neutral axis alone
        fb = fit(T3[0], lambda f: rod_response("T", fa, f)[0])
        eccentric = bool(np.any(np.abs(p.positions[:, 1]) > 1e-9 * rod.w))
        if eccentric:
            # EA and the neutral-axis shift from the end's axial motion under the axial
            # force and under the torque (the stretch-bending coupling of an eccentric
            # stiff section), by least squares in (log fa, zeta) within bounds
            from scipy.optimize import least_squares

            def resid(v):
                fa_, z = float(np.exp(v[0])), float(v[1])
                return [rod_response("Fx", fa_, fb, z)[1] / F3[1] - 1.0,
                        rod_response("T", fa_, fb, z)[1] / T3[1] - 1.0]

            sol = least_squares(resid, [np.log(2.0), 0.2], bounds=([0.0, 0.0], [np.log(_RIGID), 1.0]),
                                xtol=1e-6)
            fa, zeta = float(np.exp(sol.x[0])), float(sol.x[1])
        else:
            fa = fit(F3[1], lambda f: rod_response("Fx", f, fb)[1])
        Tr, Fr = rod_response("T", fa, fb, zeta), rod_response("Fx", fa, fb, zeta)
        info.update(EA_factor=fa, EI_factor=fb, neutral_axis_shift=zeta,
                    end_response_3d={"T": T3.tolist(), "Fx": F3.tolist()},
                    end_response_rod={"T": Tr.tolist(), "Fx": Fr.tolist()})
    M = None
    if N >= 2:
        C3 = inplane_compliance(fem, fem.q0, K)
        rf = bare(fa, fb, "free", zeta)
        Cr = inplane_compliance(rf, rf.q0)
        Qr = rigid_basis(X)
        Pi = np.eye(2 * N) - Qr @ Qr.T          # onto the self-equilibrated patterns
        # (a clamp is statically determinate: on these patterns the clamped strip's
        # compliance is the free one's, up to a rigid motion that Pi removes)
        Dfull = mirror_average(Pi @ (C3 - Cr) @ Pi, X, p.radii)
        S = np.linalg.qr(np.hstack([Qr, np.eye(2 * N)]))[0][:, 3:2 * N]
        w, V = np.linalg.eigh(0.5 * (S.T @ Dfull @ S + (S.T @ Dfull @ S).T))
        floor = _EIG_FLOOR * float(w.max()) if w.max() > 0 else 1.0 / (6 * np.pi * mat.G * p.radii.max())
        clipped = int(np.sum(w < floor))
        w = np.maximum(w, floor)
        M = S @ (V * w) @ V.T @ S.T + Qr @ (Qr.T @ stokes_mobility(X, p.radii, mat.G) @ Qr) @ Qr.T
        # once more: the basis products leave round-off couplings that a mirror symmetry
        # forbids; exact zeros keep a symmetric path exactly symmetric (round-off seeds of
        # asymmetric motion otherwise grow along the path towards a fold)
        M = mirror_average(0.5 * (M + M.T), X, p.radii)
        info.update(eigenvalues_m_per_N=w.tolist(), clipped=clipped)
        if clipped:
            import warnings

            warnings.warn(f"rod local compliance: {clipped} of {w.size} calibrated modes were not "
                          "softer in 3D than in the rod (a coarse 3D mesh?); raised to "
                          f"{_EIG_FLOOR:g} x the largest", RuntimeWarning, stacklevel=3)
    info["time_s"] = time.perf_counter() - t0
    return fa, fb, M, info
