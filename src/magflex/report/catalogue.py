"""What the report expects to find: the paper's figures, the files each figure run writes,
and the design files behind them.

One entry per reproduced figure (:class:`FigureSpec`): the figure set that writes it
(``magflex figures magnetics|deformation|robots``), its file stem in the run folder, the
extensions written beside the PNG and the paper's caption in our words.  The animations
of the robots' runs are not at fixed names (the run folders end in ``-quick`` for quick
runs): :mod:`magflex.report.collect` reads them from ``robots_summary.json``.

This is data, not logic; the figure modules (:mod:`magflex.figures`) are the source of
the file names (``tests/test_report.py`` checks the magnetics set against a real run; a
complete ``make demo`` report checks the others).
"""
from __future__ import annotations

from dataclasses import dataclass

SETS = ("magnetics", "deformation", "robots")

SUMMARIES = {"magnetics": "magnetics_summary.json", "deformation": "deformation_summary.json",
             "robots": "robots_summary.json"}


@dataclass(frozen=True)
class FigureSpec:
    """One reproduced figure: ``stem``.png plus ``stem``.<each of data> in the run folder."""

    stem: str
    figure_set: str
    paper: str          # the paper's figure number, e.g. "Fig. 9"
    caption: str
    data: tuple = ("csv",)


FIGURES = (
    FigureSpec("fig03b_mooney_rivlin", "deformation", "Fig. 3(b)",
               "uniaxial nominal stress of the paper's Mooney-Rivlin law and of the stable "
               "Ogden law fitted to it (silicone-stable); the paper law's unstable range marked"),
    FigureSpec("fig06_compression", "deformation", "Fig. 6",
               "compression: length change of examples/compression.toml against the field, "
               "(a) both laws, (b) other gaps; loading and unloading branches"),
    FigureSpec("fig06c_deformed", "deformation", "Fig. 6(c)",
               "the compressed strip at the largest converged field (paper law), coloured by "
               "displacement", ("vtu",)),
    FigureSpec("fig06c_deformed_silicone_stable", "deformation", "Fig. 6(c)",
               "the same strip with the stable law, in contact at 250 mT", ("vtu",)),
    FigureSpec("fig07_bending", "deformation", "Fig. 7",
               "bending: angle of examples/bending.toml (field at 45 deg) against the field; "
               "(b) other gaps"),
    FigureSpec("fig07c_deformed", "deformation", "Fig. 7(c)",
               "the bent strip at the largest field, coloured by displacement", ("vtu",)),
    FigureSpec("fig08_compressive_bending", "deformation", "Fig. 8",
               "compressive bending: angle of examples/compressive_bending.toml; (b) other "
               "strip widths (the paper's 'thickness')"),
    FigureSpec("fig08c_deformed", "deformation", "Fig. 8(c)",
               "the strip with its row along one side at the largest converged field",
               ("vtu",)),
    FigureSpec("fig09_force_vs_gap", "magnetics", "Fig. 9",
               "forces on P3 and P4 (positive towards the origin) against the surface gap D, "
               "100 mT along the row; multipole (solid) and dipole (dashed)"),
    FigureSpec("fig10_force_vs_field", "magnetics", "Fig. 10",
               "the same forces against the field 0-200 mT at D = R"),
    FigureSpec("fig11_torque_vs_angle_gap", "magnetics", "Fig. 11",
               "torque on the row against its angle to the field, D = 0.25R ... R, 50 mT "
               "(signed z component, ccw +)"),
    FigureSpec("fig12_torque_vs_angle_field", "magnetics", "Fig. 12",
               "torque against the angle from the y axis, D = R, 25-100 mT"),
    FigureSpec("fig13_swimmer", "robots", "Fig. 13(a-b)",
               "the swimmer at rest and at its largest field, tip opening and grip force "
               "against the field (examples/swimmer.toml)"),
    FigureSpec("fig13c_swimming", "robots", "Fig. 13(c)",
               "the swimmer in time: centroid and tails over its cycles "
               "(examples/swimmer_motion.toml)"),
    FigureSpec("fig14_transporter", "robots", "Fig. 14(b)",
               "the transporter gripping its bead (examples/transporter.toml)"),
    FigureSpec("fig14c_transport", "robots", "Fig. 14",
               "the transport run: robot and bead under the gradient "
               "(examples/transporter_motion.toml)"),
    FigureSpec("fig15_gripper", "robots", "Fig. 15(b)",
               "the gripper closing on a bead (examples/gripper.toml)"),
)

# the robots' runs in time whose animations the report shows (keys of robots_summary.json)
ANIMATIONS = (("fig13c_swimming", "the swimmer's cycles"),
              ("fig14c_transport", "the transporter carrying its bead"))
ANIMATION_FORMATS = ("gif", "mp4")

# the built-in example designs each figure set runs (magnetics builds its rows in code)
DESIGNS = {
    "magnetics": (),
    "deformation": ("compression", "bending", "compressive_bending"),
    "robots": ("swimmer", "transporter", "gripper", "swimmer_motion", "transporter_motion"),
}


def figures_of(figure_set: str) -> tuple:
    """The :class:`FigureSpec` entries written by ``figure_set``."""
    return tuple(f for f in FIGURES if f.figure_set == figure_set)
