"""Four-sphere row of the paper's Fig. 9 by magpylib-material-response vs our multipole.

Row of four iron spheres (R = 180 um, mu_r = 1000) along x with surface gaps
D = 0.2R ... 2R, in a 100 mT field along the row.  Reference: our multipole solver
at rtol 1e-9.  Compared:

* magflex multipole at rtol 1e-6 and the mutual point-dipole model (for context);
* magpylib-material-response (method of moments on cuboid cells): each sphere is
  cut into cubes on a grid whose centres lie inside it, n cells across the diameter
  (cube edge adjusted to conserve the volume), solved by
  ``apply_demag`` (susceptibility 999, applied field via ``H_ext``).  The force on
  the end sphere is the magnetic-charge integral F = sum over its cell faces of
  (J . n) * int H_other dA (2x2 Gauss points per face, H_other = field of the other
  three spheres' solved cells from magpylib), i.e. the exact force on the
  discretised magnetisation; its error is the discretisation error.

Force compared: F_x on the end sphere (index 0; attracted towards +x).  Errors are
relative to the reference.  Exits 0 with a message if the package is missing.
Usage: python benchmarks/bench_magpylib_material_response.py [n_cells ...]
"""
from __future__ import annotations

import sys
import time

import numpy as np

try:
    import magpylib as magpy
    from magpylib_material_response.demag import apply_demag
    try:
        from magpylib_material_response import disable_logging
        disable_logging()
    except Exception:  # older/newer versions: logging is only cosmetic
        pass
except Exception as exc:  # pragma: no cover - depends on the environment
    print(f"magpylib-material-response is unavailable ({exc}); nothing to compare.")
    sys.exit(0)

from magflex.design.particles import Particles
from magflex.fields import UniformField
from magflex.magnetics import solve
from magflex.units import MU0

R = 180e-6
B0 = 0.1
CHI = 999.0
GAPS = (0.2, 0.5, 1.0, 2.0)


def sphere_cells(center, n):
    """Centres of a grid of spacing 2R/n lying inside the sphere, and a cube edge that
    makes the cells' total volume equal the sphere's (the raw staircase volume is off
    by up to 20 % at these resolutions; cubes then leave or overlap a few % gaps)."""
    h = 2 * R / n
    g = (np.arange(n) - (n - 1) / 2) * h
    X = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    X = X[np.linalg.norm(X, axis=1) < R]
    a = (4 / 3 * np.pi * R ** 3 / len(X)) ** (1 / 3)
    return X + center, a


def mmr_force(centers, n):
    """Solve with apply_demag; return (F_x on sphere 0, solve time, cell count)."""
    cells, owner = [], []
    for k, c in enumerate(centers):
        X, a = sphere_cells(c, n)
        cells += [magpy.magnet.Cuboid(polarization=(0, 0, 0), dimension=(a, a, a), position=p)
                  for p in X]
        owner += [k] * len(X)
    owner = np.array(owner)
    coll = magpy.Collection(*cells)
    coll.H_ext = (B0, 0.0, 0.0)  # mu0 H in tesla
    t = time.perf_counter()
    solved = apply_demag(coll, susceptibility=CHI, inplace=False)
    t_solve = time.perf_counter() - t
    src = solved.sources_all
    J = np.array([s.polarization for s in src])          # T
    P = np.array([s.position for s in src])
    others = [s for s, o in zip(src, owner) if o != 0]
    # faces of sphere 0's cells, 2x2 Gauss points each
    gp = np.array([-1, 1]) / np.sqrt(3) * a / 2
    pts, wts = [], []
    for ax in range(3):
        u, v = [d for d in range(3) if d != ax]
        for sgn in (-1, 1):
            nvec = np.zeros(3)
            nvec[ax] = sgn
            for s in gp:
                for q in gp:
                    off = np.zeros(3)
                    off[ax] = sgn * a / 2
                    off[u], off[v] = s, q
                    pts.append(P[owner == 0] + off)
                    wts.append((J[owner == 0] @ nvec) * (a * a / 4))
    pts = np.concatenate(pts)
    wts = np.concatenate(wts)
    H = np.asarray(magpy.getH(others, pts, sumup=True)).reshape(-1, 3)   # A/m
    F = (wts[:, None] * H).sum(axis=0)   # sigma_J * H dA: (T)(A/m)(m^2) = N
    return F[0], t_solve + (time.perf_counter() - t - t_solve), len(src)


def main(ns):
    f = UniformField(B0, direction=(1, 0, 0))
    print(f"{'gap':>5} {'method':>26} {'cells':>6} {'time s':>8} {'F_x end (N)':>13} {'rel err':>9}")
    print("-" * 72)
    for g in GAPS:
        p = Particles.row(4, f"{g} R", radius=R, material="iron-linear")
        ref = solve(p, f, method="multipole", rtol=1e-9)
        Fref = ref.forces[0, 0]
        print(f"{g:>4}R {'multipole rtol 1e-9 (ref)':>26} {'':>6} {ref.info['time_s']:8.3f} "
              f"{Fref:13.6e} {'-':>9}   (degree {ref.degree})")
        t = time.perf_counter()
        r6 = solve(p, f, method="multipole", rtol=1e-6)
        t6 = time.perf_counter() - t
        print(f"{'':>5} {'multipole rtol 1e-6':>26} {'':>6} {t6:8.3f} {r6.forces[0, 0]:13.6e} "
              f"{abs(r6.forces[0, 0] - Fref) / abs(Fref):9.1e}")
        t = time.perf_counter()
        rd = solve(p, f, method="dipole")
        td = time.perf_counter() - t
        print(f"{'':>5} {'magflex dipole':>26} {'':>6} {td:8.3f} {rd.forces[0, 0]:13.6e} "
              f"{abs(rd.forces[0, 0] - Fref) / abs(Fref):9.1e}")
        for n in ns:
            try:
                Fx, tm, nc = mmr_force(p.positions, n)
            except Exception as exc:  # report, keep going
                print(f"{'':>5} {'mmr n=%d' % n:>26} failed: {exc}")
                continue
            print(f"{'':>5} {'mag.-material-resp. n=%d' % n:>26} {nc:>6} {tm:8.3f} {Fx:13.6e} "
                  f"{abs(Fx - Fref) / abs(Fref):9.1e}")
        sys.stdout.flush()


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [4, 6, 8, 10])
