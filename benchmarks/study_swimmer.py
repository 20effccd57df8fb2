"""What moves the swimmer: examples/swimmer_motion.toml (2 Hz square wave, 150 mT, water,
floor mu 0.5/0.4, free base) and its variants, 2 cycles each: frequency (1, 2, 4 Hz), field
(100, 150, 180 mT), duty (0.25, 0.5, 0.75), fluid (water = quasi-steady, stokes) with and
without the floor (mu_k = mu_s = 0.5 where compared with Stokes), on the example's body and
on the tests' simple body (analytic local compliance, rigid roots, dipole magnetics, 100 mT
at 5 Hz, 0.02 s edges).  For each: the net displacement of the mass centroid over the
second cycle (the first carries the start), in um and body lengths per cycle, and the speed.

Writes out/swimmer_study/study.csv and study.png (the runs in out/swimmer_study/runs/).

Run: .venv/bin/python benchmarks/study_swimmer.py [--out out] [--only case,case]
"""
import argparse
import copy
import sys
from pathlib import Path

import numpy as np

from magflex.examples import path as example
from magflex.io import write_csv
from magflex.io.plot import pyplot, save_figure
from magflex.robots.designfile import load_robot
from magflex.robots.floor import FloorFriction
from magflex.robots.fluid import FluidModel
from magflex.robots.simulate import run

ap = argparse.ArgumentParser()
ap.add_argument("--out", default="out")
ap.add_argument("--only", help="comma-separated case names (default: all)")
args = ap.parse_args()
folder = Path(args.out) / "swimmer_study"
base = load_robot(example("swimmer_motion"))


def variant(name, period=None, B=None, duty=None, fluid=None, floor=True, same_mu=False):
    d = copy.copy(base)
    d.robot = copy.copy(base.robot)
    p = d.robot.program = copy.copy(base.robot.program)
    if period is not None:
        p.rise_time = p.rise_time * period / p.period
        p.period = period
    if B is not None:
        p.B = B
    if duty is not None:
        p.duty = duty
    if fluid is not None:
        d.fluid = FluidModel(fluid, viscosity=1e-3, density=1000.0)
    # Stokes (no inertia) takes no static-to-kinetic weakening: mu_k = mu_s there (and in
    # the water case that it is compared with)
    d.floor = (FloorFriction(0.5, 0.5 if (fluid == "stokes" or same_mu) else 0.4) if floor else None)
    d.environment = dict(base.environment, floor=floor)
    d.simulation = dict(base.simulation, cycles=2)
    d.name = name
    return d


SIMPLE = """
name = "simple"
[robot]
material = "silicone-stable"
template = "swimmer"
local_compliance = "stokes"
joints = "rigid"
[robot.parameters]
n_elements = 8
[program]
waveform = "square"
B = "100 mT"
direction = [1, 0, 0]
period = "0.2 s"
rise_time = "0.02 s"
[fluid]
model = "{fluid}"
[environment]
floor = {floor}
friction = 0.5
friction_kinetic = 0.5
[solver]
method = "dipole"
[simulation]
cycles = 2
"""


def simple(name, fluid, floor):
    import tomllib

    from magflex.robots.designfile import RobotDesign

    d = RobotDesign(tomllib.loads(SIMPLE.format(fluid=fluid, floor=str(floor).lower())))
    d.name = name
    return d


cases = [("water_floor_2Hz", {}), ("water_floor_1Hz", {"period": 1.0}), ("water_floor_4Hz", {"period": 0.25}),
         ("water_floor_100mT", {"B": 0.10}), ("water_floor_180mT", {"B": 0.18}),
         ("water_floor_duty25", {"duty": 0.25}), ("water_floor_duty75", {"duty": 0.75}),
         ("water_nofloor_2Hz", {"floor": False}), ("water_floor_mu_k05", {"same_mu": True}),
         ("stokes_floor_2Hz", {"fluid": "stokes"}), ("stokes_nofloor_2Hz", {"fluid": "stokes", "floor": False}),
         ("simple_water_floor", {"simple": ("quasi-steady", True)}),
         ("simple_water_nofloor", {"simple": ("quasi-steady", False)}),
         ("simple_stokes_floor", {"simple": ("stokes", True)}),
         ("simple_stokes_nofloor", {"simple": ("stokes", False)})]
if args.only:
    wanted = {c.strip() for c in args.only.split(",")}
    unknown = wanted - {c for c, _ in cases}
    if unknown:
        ap.error(f"--only: unknown case(s) {sorted(unknown)}; the cases are {[c for c, _ in cases]}")
    cases = [(c, kw) for c, kw in cases if c in wanted]
rows = []
for name, kw in cases:
    d = simple(name, *kw["simple"]) if "simple" in kw else variant(name, **kw)
    s = run(d, out=str(folder / "runs"), progress=None, animate=False, vtu=False)
    P = s["period"]
    tr = s["trajectory"]
    t = np.array([r["t"] for r in tr])
    x = np.array([r["centroid"][0] for r in tr])
    op = np.array([r["opening"] for r in tr])
    dx2 = float(np.interp(2 * P, t, x) - np.interp(P, t, x))
    rows.append({"case": name, "fluid": d.fluid.model, "floor": kw.get("floor", True),
                 "mu_k": d.floor.mu_k if d.floor else None,
                 "frequency_Hz": 1 / P, "B_T": d.robot.program.B, "duty": d.robot.program.duty,
                 "converged": s["converged"], "stroke_m": float(op.max() - op.min()),
                 "net_2_cycles_m": s["net_displacement"][0], "second_cycle_m": dx2,
                 "body_lengths_per_cycle": dx2 / s["body_length"], "speed_m_per_s": dx2 / P,
                 "reynolds": s["reynolds"], "steps": s["counters"]["steps"],
                 "time_s": round(s["counters"]["time_s"], 1)})
    r = rows[-1]
    print(f"{name:22s} stroke {r['stroke_m'] * 1e6:7.2f} um  2nd cycle {dx2 * 1e6:+9.4f} um  "
          f"({r['body_lengths_per_cycle']:+.2e} BL/cycle)  {r['time_s']} s  converged {r['converged']}",
          flush=True)
write_csv(folder / "study.csv", rows)
plt = pyplot()
fig, ax = plt.subplots(figsize=(7.5, 4.2))
ax.axhline(0.0, color="0.6", lw=0.8)
ax.bar(range(len(rows)), [r["second_cycle_m"] * 1e6 for r in rows],
       color=["C0" if r["fluid"] != "stokes" else "C1" for r in rows])
ax.set_xticks(range(len(rows)), [r["case"].replace("_", "\n", 1) for r in rows], fontsize=7, rotation=45,
              ha="right")
ax.set(ylabel="net displacement in cycle 2 (um, +x: tails first)",
       title="swimmer: what moves it (blue water, orange Stokes)")
ax.grid(alpha=0.3, axis="y")
fig.tight_layout()
save_figure(fig, folder / "study.png")
print(f"wrote {folder / 'study.csv'}, {folder / 'study.png'}")
sys.exit(0 if all(r["converged"] for r in rows) else 3)
