"""Validation tables computed from the files the figure runs wrote.

Each check is a :class:`Check`: what is compared, the reference (a closed form, the paper's
constants or claims, or the 3D FEM numbers of the README's deformation table), our number
read from a run's CSV/JSON, and the files it was read from (``sources``, file names as
copied into the report).  Nothing here is hand-copied from a previous run: a check whose
file is missing says so in ``ours``.

References that are not ours:
* the paper's constants C10 = 0.0308 MPa, C01 = -0.0201 MPa (its section 2) and its claims
  (forces fall with the gap, torque largest at 45 deg, the steep compression at 185-225 mT);
* closed forms: F, T proportional to B^2 for linear iron; T = A sin 2theta for a rigid row
  of linear spheres; the uniaxial Mooney-Rivlin stress P = 2(l - l^-2)(C10 + C01/l), zero
  at l = -C01/C10, tangent zero at the root of C10 l^4 + 2 C10 l + 3 C01 = 0;
* the 3D FEM column of the README's "Validation of the deformation models" table
  (``benchmarks/bench_rod_vs_3d.py``, not re-run by the report), parsed by
  :func:`parse_fem_table`.
"""
from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PAPER_C10, PAPER_C01 = 0.0308e6, -0.0201e6      # Pa, the paper's fitted Mooney-Rivlin law
PAPER_G_PRINTED = 0.0107e6                       # Pa, the paper's printed (C10 + C01)


@dataclass
class Check:
    """One row of a validation table (text cells; ``sources`` are file names)."""

    figure: str
    check: str
    reference: str
    ours: str
    difference: str
    sources: tuple


def read_csv(path: Path) -> list[dict] | None:
    """The rows of a CSV file as dicts of strings; None when the file is absent."""
    if not Path(path).is_file():
        return None
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _select(rows, **match) -> list[dict]:
    return [r for r in rows if all(r[k] == v for k, v in match.items())]


def _col(rows, name) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


def _rel(ours, ref) -> str:
    """ours / ref - 1 in percent (as the README's tables: -2% is 2% smaller in magnitude)."""
    return f"{100 * (ours / ref - 1):+.2f}%"


def _missing(figure, check, reference, source) -> Check:
    return Check(figure, check, reference, f"not computed: {source} is missing", "", (source,))


def magnetics_checks(runs: Path) -> list[Check]:
    """Checks of Figs. 9-12 from their CSVs in ``runs`` (multipole rows; linear iron for the
    closed forms, saturating iron where it shows the departure from them)."""
    out = []
    f9 = read_csv(runs / "fig09_force_vs_gap.csv")
    src = "fig09_force_vs_gap.csv"
    if f9 is None:
        out.append(_missing("Fig. 9", "forces fall as the gap grows", "the paper", src))
    else:
        for mat in ("iron-linear", "iron"):
            sel = _select(f9, material=mat, method="multipole")
            F4 = _col(sel, "F4_N")
            falls = bool(np.all(np.diff(F4) < 0))
            out.append(Check("Fig. 9", f"force on P4 falls as the gap grows ({mat})",
                             "the paper: the force decreases with the gap",
                             "yes" if falls else "no", "holds" if falls else "does not hold", (src,)))
        lin = _select(f9, material="iron-linear")
        mp, dp = _select(lin, method="multipole"), _select(lin, method="dipole")
        g = _col(mp, "D_over_R")
        k = int(np.argmin(g))
        ratio = float(mp[k]["F4_N"]) / float(dp[k]["F4_N"])
        out.append(Check("Fig. 9", f"multipole / mutual-dipole force on P4 at D = {g[k]:g}R (iron-linear)",
                         "the dipole model underestimates close-gap attraction (ratio > 1)",
                         f"{ratio:.3f}", "holds" if ratio > 1 else "does not hold", (src,)))
    f10 = read_csv(runs / "fig10_force_vs_field.csv")
    src = "fig10_force_vs_field.csv"
    if f10 is None:
        out.append(_missing("Fig. 10", "F proportional to B^2", "closed form", src))
    else:
        for mat in ("iron-linear", "iron"):
            sel = _select(f10, material=mat, method="multipole")
            B, F4 = _col(sel, "B_T"), _col(sel, "F4_N")
            i1, i2 = int(np.argmax(B)), int(np.argmin(abs(B - B.max() / 2)))
            q = F4[i1] / F4[i2]
            ref = (B[i1] / B[i2]) ** 2
            out.append(Check("Fig. 10", f"F4({B[i1] * 1e3:g} mT) / F4({B[i2] * 1e3:g} mT) ({mat})",
                             f"{ref:g} (F proportional to B^2, linear iron)", f"{q:.4f}",
                             _rel(q, ref) + ("" if mat == "iron-linear" else " (saturation)"), (src,)))
    out += _torque_checks(runs)
    return out


def _sin2_fit(theta_deg, T):
    """Amplitude of the least-squares fit T = A sin 2theta and the largest residual / |A|."""
    s = np.sin(2 * np.radians(theta_deg))
    A = float(s @ T / (s @ s)) if s @ s > 0 else 0.0
    # (no angle strictly between 0 and 90 deg, or no torque: the departure is undefined)
    return A, float(np.max(np.abs(T - A * s)) / abs(A)) if A != 0 else float("nan")


def _torque_checks(runs: Path) -> list[Check]:
    out = []
    f11 = read_csv(runs / "fig11_torque_vs_angle_gap.csv")
    src = "fig11_torque_vs_angle_gap.csv"
    if f11 is None:
        out.append(_missing("Fig. 11", "torque largest at 45 deg", "the paper; sin 2theta law", src))
    else:
        peaks = []
        for D in sorted({r["D_over_R"] for r in f11}, key=float):
            sel = _select(f11, material="iron-linear", method="multipole", D_over_R=D)
            th, T = _col(sel, "theta_deg"), _col(sel, "torque_z_Nm")
            A, resid = _sin2_fit(th, T)
            peaks.append(abs(A))
            out.append(Check("Fig. 11", f"torque against angle, D = {float(D):g}R (iron-linear): peak "
                             "angle; largest departure from A sin 2theta",
                             "45 deg (the paper); T = A sin 2theta exactly (rigid linear row)",
                             f"{th[int(np.argmax(abs(T)))]:g} deg; A = {A * 1e6:.4g} uN m",
                             f"{resid:.1e} of |A|", (src,)))
        falls = bool(np.all(np.diff(peaks) < 0))
        out.append(Check("Fig. 11", "torque amplitude falls as the gap grows", "the paper",
                         " > ".join(f"{p * 1e6:.3g}" for p in peaks) + " uN m",
                         "holds" if falls else "does not hold", (src,)))
    f12 = read_csv(runs / "fig12_torque_vs_angle_field.csv")
    src = "fig12_torque_vs_angle_field.csv"
    if f12 is None:
        out.append(_missing("Fig. 12", "T proportional to B^2", "closed form", src))
    else:
        for mat in ("iron-linear", "iron"):
            sel = [r for r in _select(f12, material=mat, method="multipole")
                   if abs(float(r["theta_deg"]) - 45.0) < 1e-9]
            if not sel:
                continue
            B, T = _col(sel, "B_T"), _col(sel, "torque_z_Nm")
            q, ref = T[int(np.argmax(B))] / T[int(np.argmin(B))], (B.max() / B.min()) ** 2
            out.append(Check("Fig. 12", f"T({B.max() * 1e3:g} mT) / T({B.min() * 1e3:g} mT) at 45 deg ({mat})",
                             f"{ref:g} (T proportional to B^2, linear iron)", f"{q:.4f}",
                             _rel(q, ref) + ("" if mat == "iron-linear" else " (saturation)"), (src,)))
    return out


def mooney_rivlin_reference(C10=PAPER_C10, C01=PAPER_C01) -> dict:
    """Closed forms of the uniaxial Mooney-Rivlin law: the compressive stretch where the
    nominal stress is zero again (-C01/C10) and where its tangent vanishes (the real root in
    (0, 1) of C10 l^4 + 2 C10 l + 3 C01 = 0), and G = 2(C10 + C01)."""
    roots = np.roots([C10, 0.0, 0.0, 2 * C10, 3 * C01])
    real = [r.real for r in roots if abs(r.imag) < 1e-12 and 0 < r.real < 1]
    return {"zero_stress": -C01 / C10, "tangent_zero": float(real[0]), "G": 2 * (C10 + C01)}


def _zero_crossing(x, y) -> float | None:
    """Linear interpolation of the first sign change of y (x ascending); None without one."""
    changes = np.nonzero(np.sign(y[:-1]) != np.sign(y[1:]))[0]
    if changes.size == 0:
        return None
    k = int(changes[0])
    return float(x[k] - y[k] * (x[k + 1] - x[k]) / (y[k + 1] - y[k]))


def deformation_checks(runs: Path, summary: dict | None, fem_rows: list[dict] | None) -> list[Check]:
    """Fig. 3(b) against the closed forms; Figs. 6-8 (rod, this run) against the README's 3D FEM."""
    out = []
    ref = mooney_rivlin_reference()
    src = "fig03b_mooney_rivlin.csv"
    f3 = read_csv(runs / src)
    if f3 is None:
        out.append(_missing("Fig. 3(b)", "zero-stress and stability stretches", "closed form", src))
    else:
        lam, P = _col(f3, "stretch"), _col(f3, "nominal_stress_Pa")
        comp = lam < 1
        z = _zero_crossing(lam[comp], P[comp])
        out.append(Check("Fig. 3(b)", "compressive stretch where the paper law's stress is zero again",
                         f"-C01/C10 = {ref['zero_stress']:.4f}",
                         "no zero in the plotted range" if z is None else
                         f"{z:.4f} (interpolated on the plotted grid)",
                         "" if z is None else _rel(z, ref["zero_stress"]), (src,)))
        stable = np.array([r["stable"] == "True" for r in f3])
        first = float(lam[np.argmax(stable)])
        step = float(lam[1] - lam[0])
        out.append(Check("Fig. 3(b)", "smallest stable stretch (dP/dl > 0) marked in the figure",
                         f"root of C10 l^4 + 2 C10 l + 3 C01: {ref['tangent_zero']:.4f}",
                         f"{first:.3f} (first stable grid point, step {step:g})",
                         "within one grid step" if 0 <= first - ref["tangent_zero"] <= step + 1e-12
                         else "outside one grid step", (src,)))
    if summary is not None and "fig03b" in summary:
        G = summary["fig03b"]["G_Pa"]
        out.append(Check("Fig. 3(b)", "shear modulus of the paper's law",
                         f"2(C10 + C01) = {ref['G'] / 1e3:.4g} kPa (the paper prints "
                         f"{PAPER_G_PRINTED / 1e3:.3g} kPa = C10 + C01: erratum)",
                         f"{G / 1e3:.4g} kPa", _rel(G, ref["G"]), ("deformation_summary.json",)))
    out += _fold_checks(summary)
    out += _rod_vs_fem(runs, fem_rows)
    return out


def _fold_checks(summary) -> list[Check]:
    """The field where the paper-law compression stops (fold, instability) from the summary."""
    if summary is None or "fig06:design" not in summary:
        return [_missing("Fig. 6", "end of the stable compression", "the paper: steep at 185-225 mT",
                         "deformation_summary.json")]
    ev = summary["fig06:design"]["events"]
    first = {}
    for e in sorted((e for e in ev if "B" in e and e.get("kind")), key=lambda e: e["B"]):
        first.setdefault(e["kind"], e["B"])     # the first field of each kind of event
    kinds = [f"{k} at {B * 1e3:.1f} mT" for k, B in first.items()]
    return [Check("Fig. 6", "where the compressed row's paper-law path ends (rod)",
                  "the paper: steep response between 185 and 225 mT",
                  "; ".join(kinds[:4]) or "no events", "see Decisions (pull-in reading)",
                  ("deformation_summary.json",))]


_CASES = {"compression": ("fig06_compression", "length_change", 1e6, "um", 0),
          "bending": ("fig07_bending", "bending_angle", 1.0, "deg", 1),
          "compressive bending": ("fig08_compressive_bending", "bending_angle", 1.0, "deg", 1)}
_NUM = re.compile(r"[−-]?\d+(?:\.\d+)?")


def _numbers(cell: str) -> list[float]:
    return [float(m.replace("−", "-")) for m in _NUM.findall(cell)]


def parse_fem_table(table: list[list[str]]) -> list[dict]:
    """Rows of the README's rod-vs-3D-FEM table (header: case | field | rod | 3D FEM | ...):
    ``{"case", "B_T", "rod", "fem"}``, each value the cell's numbers as a list of floats
    (length change in um and, for the bending cases, the angle in deg)."""
    rows, case = [], None
    for cells in table[1:]:
        if len(cells) < 4:
            continue
        if cells[0].strip():
            case = next((k for k in sorted(_CASES, key=len, reverse=True)
                         if cells[0].strip().lower().startswith(k)), None)
        field = _numbers(cells[1])
        if case is None or not field or "mT" not in cells[1]:
            continue
        rows.append({"case": case, "B_T": field[0] * 1e-3, "rod": _numbers(cells[2]),
                     "fem": _numbers(cells[3])})
    return rows


def _rod_vs_fem(runs: Path, fem_rows) -> list[Check]:
    if not fem_rows:
        return [Check("Figs. 6-8", "rod (this run) against the 3D FEM",
                      "README table 'Validation of the deformation models'",
                      "not computed: the README's table was not found or not parsed", "", ("README.md",))]
    out, cache = [], {}
    for r in fem_rows:
        stem, key, scale, unit, idx = _CASES[r["case"]]
        src = f"{stem}.csv"
        if stem not in cache:
            cache[stem] = read_csv(runs / src)
        rows = cache[stem]
        label = f"{r['case']}, {r['B_T'] * 1e3:g} mT"
        if rows is None:
            out.append(_missing("Figs. 6-8", label, "3D FEM", src))
            continue
        at = [x for x in rows if x["variant"] == "design" and x["branch"] == "loading"
              and abs(float(x["B_T"]) - r["B_T"]) < 1e-9]
        hit = [x for x in at if x["converged"] == "True"]
        if len(r["fem"]) <= idx:
            continue
        fem, rod_readme = r["fem"][idx], r["rod"][idx] if len(r["rod"]) > idx else None
        what = "length change" if key == "length_change" else "bending angle"
        ref = f"3D FEM {fem:g} {unit} (README; rod there {rod_readme:g})"
        if not hit:
            why = "not converged at this field" if at else "this field is not in this run's sweep"
            out.append(Check("Figs. 6-8", f"{what}: {label}", ref, f"not compared: {why}", "",
                             (src, "README.md")))
            continue
        ours = float(hit[0][key]) * scale
        out.append(Check("Figs. 6-8", f"{what}: {label}", ref, f"{ours:.4g} {unit}", _rel(ours, fem),
                         (src, "README.md")))
    return out


def robot_numbers(summary: dict | None) -> list[Check]:
    """Our robots' numbers from ``robots_summary.json`` (their 3D FEM references are in the
    README's validation table: benchmarks, not re-run here)."""
    src = ("robots_summary.json",)
    if summary is None:
        return [_missing("Figs. 13-15", "robots", "", "robots_summary.json")]
    out = []
    for key in ("fig13_swimmer", "fig14_transporter", "fig15_gripper"):
        s = summary.get(key)
        if s is None:
            continue
        text = (f"opening change {s['opening_change_m'] * 1e6:.4g} um, grip {s['grip_force_N'] * 1e3:.4g} mN"
                + (f"; threshold gradient {s['transport']['threshold_gradient_T_per_m']:.3g} T/m, "
                   f"moves: {s['transport']['moves']}" if s.get("transport") else ""))
        ref = ("3D FEM of the same body: the README's validation table (benchmark, full run)"
               if key == "fig15_gripper" else "no reference computed here (our numbers)")
        out.append(Check(key.split("_")[0].replace("fig", "Fig. "), f"{s['design']} at its largest field",
                         ref, text,
                         "converged" if s["converged"] else "not converged", src))
    for key in ("fig13c_swimming", "fig14c_transport"):
        s = summary.get(key)
        if s is None:
            continue
        dx = s["net_displacement_m"]
        out.append(Check(key.split("_")[0].replace("fig", "Fig. "), f"{s['design']} in time",
                         "no reference computed here (the integrator's checks: README validation table)",
                         f"net displacement ({dx[0] * 1e6:.4g}, {dx[1] * 1e6:.4g}) um; "
                         f"Re_f = {s['reynolds']:.3g}" if s.get("reynolds") is not None else
                         f"net displacement ({dx[0] * 1e6:.4g}, {dx[1] * 1e6:.4g}) um",
                         "converged" if s["converged"] else "not converged", src))
    return out
