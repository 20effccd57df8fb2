"""Constants shared by the FEM matrix modules (sizes in units of the particle radius R)."""
from __future__ import annotations

MIN_CLEARANCE = 0.05  # x R: smallest matrix layer between a sphere and the outer surface
MIN_GAP = 0.05        # x R: smallest surface gap between two spheres in the reference state
PLANE_STRESS = ("sigma33", "incompressible")
FORMULATIONS = ("mixed", "displacement")
SOLVERS = ("auto", "sparsecholesky", "umfpack")
# "auto": UMFPACK below this many factorised unknowns, NGSolve's sparse Cholesky above.
# Measured (2D strip, one core busy elsewhere): sparsecholesky has a ~40 ms floor per
# factorisation (1.3e3 unknowns: umfpack 7 ms, sparsecholesky 45 ms; 7e3: 80 vs 60 ms;
# 2.2e4: 0.84 s vs 0.13 s); in 3D (2e4 unknowns, Taylor-Hood) umfpack is 20x slower.
UMFPACK_MAX_DOFS = 4000
# NGSolve's TaskManager costs ~50 ms to enter: use threads only for big systems, and enter
# it once per public call (solve + condensation), never per assembly
THREAD_MIN_DOFS = 30000
# smallest substep (units of ell, or rad) a failed Newton solve is split into
MIN_SUBSTEP = 0.01
