"""Studies (``magflex sweep STUDY.toml``): a base design, parameters varied by their key path
in the design file, outputs of ``forces``, ``deform``, ``robot`` or ``simulate`` measured
at every point; each point a task on Dask, the results an xarray Dataset written point by
point to zarr, resumable after a kill.

The study file::

    [study]
    design = "bending"                  # a built-in example, or a path relative to this file
    name = "bending_gap_field"          # the output folder OUT/<name>/ (default: the file name)
    # lhs = { samples = 20, seed = 1 }  # a Latin hypercube over the parameters' bounds

    [parameters]                        # "key path in the design file" = values
    "particles.layout.gap" = ["0.5 R", "1 R", "1.5 R"]              # a list
    "field.B" = { start = "25 mT", stop = "100 mT", num = 4 }      # a range (inclusive)
    # LHS (with study.lhs): "matrix.width" = { bounds = ["0.5 mm", "0.8 mm"] }
    # each form may name its coordinate: { values = [...], name = "gap" } (default: the
    # path's last key, or the whole path with "_" when that is taken: "field.B" -> field_B)

    [[measure]]
    command = "deform"                  # forces | deform | robot | simulate
    output = "bending_angle"            # an output of the command (magflex.study.outputs)
    # at = "100 mT"                     # fields (forces, deform, robot) or times (simulate):
                                        # one value, a list, or "start:stop unit:count"
    # name = "angle"                    # the variable's name (default: the output)
    # particle = 3                      # forces: per-particle outputs (default: the last)

**Parameters.** A key path names a scalar entry of the base design (``"matrix.width"``,
``"particles.layout.gap"``, ``"program.period"``, ``"robot.parameters.half_angle"``) that the
design holds or its schema knows (``"matrix.n_elements"``); its values are checked as that
entry is (units, range: ``"20 mT"`` for a length is an error naming the entry).  Lists and
ranges form a grid (outer product, in the order of the file); a study with ``lhs`` samples
every parameter, each given ``bounds``, by a Latin hypercube (``scipy.stats.qmc``, the seed
makes it reproducible).  Gaps stay in the form they are written (multiples of R, or lengths).

**Measures.** ``at`` selects fields or times; the study's field axis ``B`` is the union of
the ``at`` fields of all measures, and every field measure with ``at`` is reported at all
of them (the traced sweep visits them anyway).  Without ``at`` a field output is read at the
point's own field: ``[field] B`` for ``forces`` and ``deform`` (so ``"field.B"`` can be a
parameter), the end of ``robot.field`` for ``robot``.  Outputs and units:
:mod:`magflex.study.outputs`.

**Results** (``OUT/<name>/``, :mod:`magflex.study.store`): ``study.zarr`` (the Dataset:
parameters as coordinates, or a ``point`` dimension with parameter variables for LHS; one
variable per measure with ``units``; ``status``, ``message``, ``time_s`` per point),
``study.json``, ``study.csv`` (units in the column names) and ``plots/*.png``.  Run again,
a study computes only the points its store does not hold; points that failed or did not
converge are kept (with their reason) and computed again only with ``retry_failed``
(``--retry-failed``).  A changed study file or base design (or magflex's code: a study's
digest includes it, as a run's signature does) starts a fresh store and keeps the old one
in ``superseded-<digest>/``.

``run_study`` returns (and ``--json`` prints) ``converged``, ``points_total``,
``points_computed``, ``points_reused``, ``points_failed``, ``store`` and more
(:mod:`magflex.study.run`).
"""
from .run import run_study
from .spec import Study, StudyFileError, load_study

__all__ = ["load_study", "run_study", "Study", "StudyFileError"]
