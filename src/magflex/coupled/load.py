"""The magnetic load of the coupled solve: forces, sphere torques and the magnetic stiffness
dF/dX on the particles at centres X in a uniform field B * direction (any magnetic
method; exact stiffness from the multipole solver, finite differences otherwise)."""
from __future__ import annotations

import numpy as np

from ..fields import UniformField
from ..geometry import pair_gaps
from ..validate import unit_vector


class MagneticLoad:
    """Magnetic forces (and stiffness) on the particles at centres X in a uniform field
    B * direction.  ``method`` / ``options`` go to :func:`magflex.magnetics.solve`.

    ``force_law`` replaces the solver by a callable ``(X, B) -> (F, T, K)`` (for model
    problems and tests).
    """

    def __init__(self, particles, direction=(1.0, 0.0, 0.0), method="multipole",
                 options=None, force_law=None, fd_step=1e-5):
        self.particles = particles
        self.direction = unit_vector(direction, "direction")
        self.method = method
        self.options = dict(options or {})
        self.force_law = force_law
        self.linear = all(m.linear for m in particles.materials)
        self.fd_step = fd_step * float(np.min(particles.radii))
        self.evaluations = 0
        self._frozen = None     # (degree, smallest gap at which it was chosen)
        self._mu = None         # effective permeabilities of the last solve (warm start)

    def _multipole_options(self, X):
        """Degree and saturation warm start for the next multipole solve.

        Along a path the states change little from one call to the next, so the degree
        the adaptive solver chose (forces changed by < rtol from the previous degree) is
        kept while the smallest surface gap stays within [0.9, 1.5] x the gap it was chosen
        at (the degree needed grows as the gap closes), and re-chosen adaptively otherwise:
        a degree chosen at a Newton iterate that overshot towards contact would otherwise
        be kept at every larger gap (measured: degree 111 chosen at a gap of 0.008 R, kept
        along a contact branch at 0.05 R, which needs ~50: ~10x the cost per solve).
        The saturation fixed point starts from the last effective permeabilities.  Both
        change the work, not the answer (to the solver's rtol).
        """
        opts = dict(self.options)
        if "degree" not in opts and self._frozen is not None and X.shape[0] > 1:
            g = float(np.min(pair_gaps(X, self.particles.radii)[2]))
            if 0.9 * self._frozen[1] <= g <= 1.5 * self._frozen[1]:
                opts["degree"] = self._frozen[0]
        if self._mu is not None and not self.linear:
            opts["mu_guess"] = self._mu
        return opts

    def _remember(self, X, r, opts):
        if not self.linear:
            self._mu = np.asarray(r.info["mu_effective"], float)
        if "degree" not in opts and X.shape[0] > 1 and r.converged:
            self._frozen = (int(r.degree), float(np.min(pair_gaps(X, self.particles.radii)[2])))

    def __call__(self, X, B, need_stiffness=True, columns=None):
        """(F, T, K): forces, sphere torques, stiffness dF/dX (columns ``columns`` of the
        flat 3N vector, or all)."""
        self.evaluations += 1
        if self.force_law is not None:
            return self.force_law(X, B)
        from ..magnetics import solve

        N = X.shape[0]
        if B == 0.0:
            z = np.zeros((N, 3))
            return z, z.copy(), np.zeros((3 * N, 3 * N))
        p = self.particles.moved(X)
        f = UniformField(B=B, direction=self.direction)
        if self.method == "multipole":
            stiff = (True if columns is None else list(columns)) if need_stiffness else False
            opts = self._multipole_options(X)
            r = solve(p, f, method="multipole", stiffness=stiff, **opts)
            self._remember(X, r, opts)
            return r.forces, r.sphere_torques, r.stiffness
        r = solve(p, f, method=self.method, **self.options)
        K = None
        if need_stiffness:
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
        if self.linear or self.force_law is not None:
            return 2.0 * F / B if B != 0 else np.zeros_like(F)
        # one-sided difference with the F already computed at B: O(dB) = 1e-4 relative error
        # in a Jacobian column (Newton and the tangent need no more), one solve instead of two
        dB = 1e-4 * max(B, 1e-3)
        Fp = self(X, B + dB, need_stiffness=False)[0]
        return (Fp - F) / dB
