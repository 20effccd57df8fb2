"""magflex's rod in time against a peer, PyElastica (Cosserat rods, explicit symplectic
stepping), on a shared case: a clamped strip with a tip mass under a suddenly applied tip
force in a damping medium (issue: tip history within 5%, and the time each takes).

The case: a straight strip of length L clamped at one end, the same bending stiffness EI
and mass per length rho A in both codes (PyElastica's rods are round: radius r; magflex's
strip w x t with w = sqrt(3) r, t = pi r / sqrt(3) has the same A and in-plane I), a tip
mass M, a tip force F across the strip switched on at t = 0 (a ramp of 1e-4 s in both), and
a mass-proportional damping force -nu m v on every node (PyElastica's
AnalyticalLinearDamper; in magflex a point force of the integrator's system).  The small
deflection (~2% of L) keeps both in the linear regime; the linear static deflection
F L^3 / (3 EI) is printed as a check.  Compared: the tip's transverse displacement at 200
times, max difference relative to the largest displacement.

Run: .venv/bin/python benchmarks/bench_pyelastica.py   (installs nothing: `pip install
pyelastica` first; `make bench` does)
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _table import rss_mb, table  # noqa: E402

import magflex as mf  # noqa: E402
from magflex.mechanics.rod.network import Arm, RodNetwork  # noqa: E402
from magflex.robots.integrator import integrate  # noqa: E402

L, r = 3e-3, 0.3e-3
w, t = np.sqrt(3) * r, np.pi * r / np.sqrt(3)
n_elem = 40
T_END = 0.06
M_TIP = 2e-7           # kg (~ a fifth of the strip's mass)
NU = 100.0             # 1/s, mass-proportional damping (zeta ~ 0.1 on the first mode)
RAMP = 1e-4            # s

# an arm carries particles: one of 1 um (3e-14 kg, no stiffness with these rod options)
speck = mf.Particles([[L / 2, 0, 0]], radius=1e-6, material="iron")
net = RodNetwork([Arm(L, w, t, speck, n_elements=n_elem)], local_compliance="none", rigid_particles=False)
rod = net.rods[0]
E = 2 * net.mat.G * (1 + net.mat.nu)
EI = E * t * w ** 3 / 12
rho = net.mat.density
F_TIP = 0.02 * L * 3 * EI / L ** 3          # 2% of L of static deflection


class Strip:
    """The integrator's system: the rod's nodes (lumped), the tip mass, the damping."""
    dim = 2

    def __init__(self):
        self.n = net.n
        v = np.full(rod.ne + 1, rod.h)
        v[0] = v[-1] = rod.h / 2
        self.m = rho * w * t * v
        self.m[-1] += M_TIP
        self.J = net.node_jacobian(0).reshape(rod.ne + 1, 2, net.n)

    def kinematics(self, z):
        return np.vstack(net.arm_nodes(z)), self.J

    def mass_tensors(self, z):
        return self.m[:, None, None] * np.eye(2)[None]

    def forces(self, tt, z, V, zdot):
        f_el, K = net.internal(z)
        s = min(tt / RAMP, 1.0)
        Q = -f_el + self.J[-1, 1] * F_TIP * s
        return {"Q": Q, "dQdz": -K, "f": -NU * self.m[:, None] * V,
                "dfdV": -NU * self.m[:, None, None] * np.eye(2)[None]}


def run_magflex():
    sysm = Strip()
    res = integrate(sysm, np.zeros(net.n), (0, T_END), rtol=1e-5, atol=1e-10, h_max=RAMP)
    ts = np.array([s.t for s in res.steps])
    y = np.array([net.arm_nodes(s.z)[0][-1, 1] for s in res.steps])
    return ts, y, res.counters["steps"]


def run_pyelastica():
    import elastica as ea

    class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping, ea.CallBacks):
        pass

    sim = Sim()
    G_shear = E / (2 * (1 + 0.5))
    crod = ea.CosseratRod.straight_rod(n_elem, np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                                       L, r, rho, youngs_modulus=E, shear_modulus=G_shear)
    crod.mass[-1] += M_TIP
    sim.append(crod)
    sim.constrain(crod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    sim.add_forcing_to(crod).using(ea.EndpointForces, np.zeros(3), np.array([0.0, F_TIP, 0.0]),
                                   ramp_up_time=RAMP)
    dl = L / n_elem
    dt = 0.01 * dl * np.sqrt(rho / E)
    # -nu m v on the nodes (and nu on the sections' spin, whose inertia magflex's rod leaves
    # out); the deprecated single constant would damp the spin by m/J ~ 1/r^2 times more
    sim.dampen(crod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=NU, time_step=dt)
    rec = {"t": [], "y": []}

    class Tip(ea.CallBackBaseClass):
        def make_callback(self, system, time, current_step):
            if current_step % every == 0:
                rec["t"].append(time)
                rec["y"].append(system.position_collection[1, -1])

    steps = int(np.ceil(T_END / dt))
    every = max(steps // 400, 1)
    sim.collect_diagnostics(crod).using(Tip)
    sim.finalize()
    ea.integrate(ea.PositionVerlet(), sim, T_END, steps, progress_bar=False)
    return np.array(rec["t"]), np.array(rec["y"]), steps


rows = []
t0 = time.perf_counter()
tm, ym, nm = run_magflex()
t_mag = time.perf_counter() - t0
try:
    t0 = time.perf_counter()
    te, ye, ne = run_pyelastica()
    t_ela = time.perf_counter() - t0
except ImportError:
    te = None
probe = np.linspace(0, T_END, 201)
Ym = np.interp(probe, tm, ym)
rows.append({"case": "clamped strip, tip mass, tip force, damping", "method": "magflex rod + BDF2 (implicit)",
             "time_s": f"{t_mag:.2f}", "steps": nm, "error": "", "memory_MB": f"{rss_mb():.0f}",
             "tip_final_um": f"{ym[-1] * 1e6:.3f}"})
if te is not None:
    Ye = np.interp(probe, te, ye)
    err = np.max(np.abs(Ym - Ye)) / np.max(np.abs(Ye))
    rows[0]["error"] = f"{err:.2%} (max |diff| / max |y| of PyElastica)"
    rows.append({"case": "clamped strip, tip mass, tip force, damping", "method": "PyElastica PositionVerlet",
                 "time_s": f"{t_ela:.2f}", "steps": ne, "error": "reference", "memory_MB": f"{rss_mb():.0f}",
                 "tip_final_um": f"{ye[-1] * 1e6:.3f}"})
print(f"static linear tip deflection F L^3 / 3EI = {F_TIP * L ** 3 / (3 * EI) * 1e6:.3f} um; "
      f"f1 (no tip mass) = {1.875104 ** 2 / (2 * np.pi) * np.sqrt(EI / (rho * w * t * L ** 4)):.1f} Hz")
table(rows, ["case", "method", "time_s", "steps", "tip_final_um", "error", "memory_MB"])
