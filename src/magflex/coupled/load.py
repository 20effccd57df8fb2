"""The magnetic load of the coupled solve: forces, sphere torques and the magnetic stiffness
dF/dX on the particles at centres X in a uniform field B * direction.

Inputs: the particles (reference state), the field direction, the magnetic ``method`` and
its ``options`` (see :func:`magflex.magnetics.solve`).  A call ``load(X, B)`` with centres
X (N, 3) m and field B (T) returns (F (N, 3) N, T (N, 3) N m, K (3N, 3N) N/m): the exact
magnetic stiffness for the multipole solver (it differentiates its own solution) and for
the dipole solver (:mod:`magflex.magnetics.dipole_stiffness`, up to its ``MAX_N`` spheres),
central differences of the forces otherwise (FEM).  ``load.last`` records how that solve converged:
``converged``, ``error_estimate`` (relative force error), ``degree``, ``message``; the
coupled solver turns a magnetic solve that did not converge into an event.

Along a path the states change little from one call to the next, so the multipole degree
the adaptive solver chose is kept (one solve instead of two or three) while the smallest
surface gap stays within [0.9, 1.5] x the gap it was chosen at.  A kept degree still
carries an error estimate: whenever the smallest gap has moved by more than
``CHECK_FRACTION`` from where the degree was last checked, the forces are also computed at
degree + 2; a change above the solver's ``rtol`` drops the kept degree (the call is solved
adaptively instead).  The saturation fixed point starts from the last effective
permeabilities (extrapolated in the applied field strength along a ramp) and mixes its
first step with the last solve's Anderson secants.  Both change the work, not the answer (to the solver's rtol).

The load is *stateful* (the kept degree, the checked gap, the warm start): ``state()`` and
``set_state()`` save and restore it, so that a resumed run repeats an interrupted one exactly.
"""
from __future__ import annotations

import numpy as np

from ..fields import UniformField
from ..geometry import min_gap
from ..magnetics.dipole_stiffness import MAX_N as DIPOLE_STIFFNESS_MAX_N
from ..validate import fail, unit_vector

KEEP_RANGE = (0.9, 1.5)   # a kept degree is used while the smallest gap is in this range x its gap
CHECK_FRACTION = 0.1      # re-check a kept degree at degree + 2 when the gap moved by this much
MU_EXTRAPOLATION = 1.0    # the warm start extra-/interpolates within this many of the last field steps
DEFAULT_RTOL = 1e-6       # the multipole solver's default tolerance


def program_field(program, t=0.0):
    """The load of a field program at time t as a function of the path's load parameter B
    (T): the whole program (uniform part, gradient, sources) scaled by B / its amplitude, so
    that B is the uniform part's magnitude; a program without a uniform part (a gradient or
    magnets alone) is scaled by B / (1 T)."""
    from ..units import to_si

    t = float(to_si(t, "time", "t"))
    amp = program.amplitude
    ref = amp if amp > 0 else 1.0

    def field(B):
        return program.at(t, scale=B / ref)
    return field


class MagneticLoad:
    """Magnetic forces (and stiffness) on the particles at centres X in a uniform field
    B * direction, or in ``field(B)`` (any applied field, e.g. :func:`program_field`: a
    gradient then gives a net force on the body); see the module docstring.

    ``force_law`` replaces the solver by a callable ``(X, B) -> (F, T, K)`` (for model
    problems and tests; it is taken as exact).  ``fd_step``: relative step (in units of the
    smallest radius) of the finite-difference stiffness (FEM; dipoles beyond the dense limit).
    """

    def __init__(self, particles, direction=(1.0, 0.0, 0.0), method="multipole",
                 options=None, force_law=None, fd_step=1e-5, field=None):
        self.particles = particles
        self.direction = unit_vector(direction, "direction")
        if field is not None and not callable(field):
            fail("field", "a callable B -> AppliedField (e.g. program_field(program, t))", field)
        self.field = field if field is not None else self._uniform
        self.method = method
        self.options = dict(options or {})
        self.force_law = force_law
        self.linear = all(m.linear for m in particles.materials)
        self.fd_step = fd_step * float(np.min(particles.radii))
        self.rtol = float(self.options.get("rtol", DEFAULT_RTOL))
        self.evaluations = 0
        self.checks = 0
        self._frozen = None     # (degree, smallest gap at which it was chosen)
        self._checked = None    # (smallest gap at the last check, its error estimate)
        self._mu = None         # effective permeabilities of the last solve (warm start)
        self._mu_prev = None    # (applied field strength, permeabilities) of the two last solves
        self._secants = None    # the saturation iteration's last Anderson secants (dX, dF)
        self.last = {"converged": True, "error_estimate": 0.0, "degree": None, "message": ""}

    def _uniform(self, B):
        return UniformField(B=B, direction=self.direction)

    # -- state (for exact resumption) ------------------------------------------------------
    def state(self) -> dict:
        """The history the next solve depends on, as plain JSON types."""
        return {"frozen": None if self._frozen is None else [int(self._frozen[0]), float(self._frozen[1])],
                "checked": None if self._checked is None else [float(v) for v in self._checked],
                "mu": None if self._mu is None else [float(v) for v in self._mu],
                "mu_history": None if self._mu_prev is None else
                [[float(h), [float(v) for v in m]] for h, m in self._mu_prev],
                "mu_secants": None if self._secants is None else [np.asarray(v, float).tolist()
                                                                  for v in self._secants]}

    def set_state(self, state: dict | None) -> None:
        state = state or {}
        fr, ch, mu = state.get("frozen"), state.get("checked"), state.get("mu")
        self._frozen = None if fr is None else (int(fr[0]), float(fr[1]))
        self._checked = None if ch is None else (float(ch[0]), float(ch[1]))
        self._mu = None if mu is None else np.asarray(mu, float)
        hist = state.get("mu_history")
        self._mu_prev = None if hist is None else [(float(h), np.asarray(m, float)) for h, m in hist]
        sec = state.get("mu_secants")
        self._secants = None if sec is None else tuple(np.asarray(v, float) for v in sec)

    # -- multipole bookkeeping -------------------------------------------------------------
    def _gap(self, X):
        return min_gap(X, self.particles.radii)

    def _multipole_options(self, X, Hs=None):
        """Degree (kept or adaptive) and saturation warm start for the next multipole solve
        (``Hs``: its applied field strength, for the warm start's extrapolation)."""
        opts = dict(self.options)
        if "degree" not in opts and self._frozen is not None and X.shape[0] > 1:
            g = self._gap(X)
            if KEEP_RANGE[0] * self._frozen[1] <= g <= KEEP_RANGE[1] * self._frozen[1]:
                opts["degree"] = self._frozen[0]
                opts["error_check"] = False
        if self._mu is not None and not self.linear:
            opts["mu_guess"] = self._mu_guess(Hs)
            if self._secants is not None:
                opts["mu_secants"] = self._secants
        return opts

    def _mu_guess(self, Hs):
        """The saturation warm start: the last effective permeabilities, taken linearly in
        the applied field strength from the last two solves while the field is within
        ``MU_EXTRAPOLATION`` of their step from the last (along a ramp, or back between them
        after a rejected step: the fixed point then starts ~ the square of a step's change
        away)."""
        hist = self._mu_prev
        if Hs is None or hist is None or len(hist) < 2:
            return self._mu
        (h0, m0), (h1, m1) = hist
        if h1 == h0 or abs((Hs - h1) / (h1 - h0)) > MU_EXTRAPOLATION:
            return self._mu
        return np.maximum(m1 + (m1 - m0) * ((Hs - h1) / (h1 - h0)), 1.0)

    def _remember(self, X, r, adaptive, Hs=None):
        if not self.linear and "mu_effective" in r.info:
            self._mu = np.asarray(r.info["mu_effective"], float)
            if Hs is not None:
                hist = (self._mu_prev or [])[-1:]
                if hist and hist[0][0] == Hs:
                    hist = []
                self._mu_prev = hist + [(float(Hs), self._mu)]
            if r.info.get("_mu_secants") is not None:
                self._secants = r.info["_mu_secants"]
        if adaptive and X.shape[0] > 1 and r.converged:
            g = self._gap(X)
            # keep the lower degree of the adaptive loop's last comparison: the force change
            # from it to r.degree, below rtol, is its error estimate (r.degree is more
            # accurate than rtol asks, and costs ~1.5-2x more per solve)
            hist = r.info.get("degree_history") or []
            L = int(hist[-2][0]) if len(hist) >= 2 and hist[-1][1] is not None else int(r.degree)
            self._frozen = (L, g)
            self._checked = (g, float(r.error_estimate or 0.0))

    def _check_kept_degree(self, p, f, X, r, opts):
        """The error estimate of a kept degree: forces at degree + 2 when the gap moved.
        Returns the estimate, or None when it exceeds rtol (the kept degree is dropped)."""
        from ..magnetics import solve

        g = self._gap(X)
        if self._checked is not None and abs(g - self._checked[0]) <= CHECK_FRACTION * self._checked[0]:
            return self._checked[1]
        self.checks += 1
        o = {k: v for k, v in opts.items() if k not in ("degree", "error_check")}
        r2 = solve(p, f, method="multipole", degree=int(r.degree) + 2, error_check=False, **o)
        scale = max(float(np.max(np.linalg.norm(r2.forces, axis=1))), 1e-300)
        err = float(np.max(np.linalg.norm(r2.forces - r.forces, axis=1))) / scale
        if err > self.rtol:
            self._frozen = self._checked = None
            return None
        self._checked = (g, err)
        return err

    # -- the call ---------------------------------------------------------------------------
    def __call__(self, X, B, need_stiffness=True, columns=None):
        """(F, T, K): forces, sphere torques, stiffness dF/dX (columns ``columns`` of the
        flat 3N vector, or all; None without ``need_stiffness``)."""
        self.evaluations += 1
        if self.force_law is not None:
            self.last = {"converged": True, "error_estimate": 0.0, "degree": None,
                         "message": "force law"}
            return self.force_law(X, B)
        from ..magnetics import solve

        N = X.shape[0]
        if B == 0.0:
            z = np.zeros((N, 3))
            self.last = {"converged": True, "error_estimate": 0.0, "degree": None,
                         "message": "zero field"}
            return z, z.copy(), np.zeros((3 * N, 3 * N))
        p = self.particles.moved(X)
        f = self.field(B)
        if self.method == "multipole":
            stiff = (True if columns is None else list(columns)) if need_stiffness else False
            Hs = float(np.max(np.linalg.norm(f.H(X), axis=1)))
            opts = self._multipole_options(X, Hs)
            kept = opts.get("error_check") is False and "degree" not in self.options
            r = solve(p, f, method="multipole", stiffness=stiff, **opts)
            err = r.error_estimate
            if kept and r.converged:
                err = self._check_kept_degree(p, f, X, r, opts)
                if err is None:                        # the kept degree is not good enough
                    opts = self._multipole_options(X, Hs)
                    kept = False
                    r = solve(p, f, method="multipole", stiffness=stiff, **opts)
                    err = r.error_estimate
            self._remember(X, r, adaptive=not kept and "degree" not in self.options, Hs=Hs)
            self.last = {"converged": bool(r.converged), "error_estimate": err,
                         "degree": int(r.degree), "message": r.message}
            return r.forces, r.sphere_torques, r.stiffness
        stiff = (True if columns is None else list(columns)) if need_stiffness else False
        analytic = self.method == "dipole" and X.shape[0] <= DIPOLE_STIFFNESS_MAX_N
        r = solve(p, f, method=self.method, **self.options, **({"stiffness": stiff} if analytic else {}))
        self.last = {"converged": bool(r.converged), "error_estimate": r.error_estimate,
                     "degree": None, "message": r.message}
        K = r.stiffness if analytic else None
        if need_stiffness and not analytic:
            K = np.zeros((3 * N, 3 * N))
            h = self.fd_step
            for col in (range(3 * N) if columns is None else columns):
                k, c = divmod(int(col), 3)
                e = np.zeros_like(X)
                e[k, c] = h
                Fp = solve(self.particles.moved(X + e), f, method=self.method, **self.options).forces
                Fm = solve(self.particles.moved(X - e), f, method=self.method, **self.options).forces
                K[:, 3 * k + c] = ((Fp - Fm) / (2 * h)).ravel()
        return r.forces, r.sphere_torques, K

    def dF_dB(self, X, B, F):
        """dF/dB (N, 3) at fixed centres: 2F/B for linear materials (F ~ B^2), else a
        one-sided difference with the F already computed at B (O(dB) = 1e-4 relative: a
        Jacobian column, Newton and the tangent need no more)."""
        if self.linear or self.force_law is not None:
            return 2.0 * F / B if B != 0 else np.zeros_like(F)
        last = self.last
        dB = 1e-4 * max(B, 1e-3)
        Fp = self(X, B + dB, need_stiffness=False)[0]
        self.last = last          # (the convergence record is that of the solve at B)
        return (Fp - F) / dB
