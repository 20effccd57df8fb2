"""The design-file schema: every key a TOML design file may hold, in one table.

:data:`SCHEMA` is a tree of :class:`Table` s (the file, ``[particles]``, its ``layout``,
``[field]``, ``[solver]``, ``[matrix]``, ``[deform]``) whose :class:`Key` s give, per key
path, the *kind* of value (a quantity of a unit dimension from
:data:`magflex.units.DIMENSIONS`, a plain number or integer in a range, one of some
strings, a 3-vector, a 3x3 matrix, a list of points, a surface gap, a field sweep, a file
path, a material), its range, and whether it is required.  Quantities are strings with
units (``"0.6 mm"``) or plain numbers in SI units; booleans are never numbers.

* :func:`check_raw` walks a parsed TOML dict and raises
  :class:`~magflex.errors.DesignFileError` for the first bad entry, naming its key path
  (``matrix.width``, ``particles.positions[2][0]``), what was expected and what was
  received.  Unknown keys are errors.  Rules that tie keys of one table together
  (exactly one of ``positions``/``layout``/``csv``; ``B`` or ``H``; solver options
  of the chosen method; a strip needs ``length``, ``width`` and ``thickness``; ...)
  belong to their table.
* :func:`check_design` adds the cross-field checks that need the built
  :class:`~magflex.design.designfile.Design`: particles inside the strip with the
  clearance and gaps the FEM mesh needs, and a guard on the size of the 3D mesh the
  default rod model calibrates with (:func:`estimate_3d_unknowns`).
* :func:`reference` lists every key path, its kind and its default.

The loader (:func:`magflex.design.designfile.design_from_dict`) calls both, so
loading a design always validates it; it then builds the objects, and the objects'
constructors see only values of the right type, dimension and range.
"""
from .checks import (FEM_MIN_CLEARANCE, FEM_MIN_GAP, MAX_3D_UNKNOWNS, check_design,
                     estimate_3d_unknowns, reference)
from .kinds import Bool, Ctx, Key, Table, show
from .tables import METHODS, SCHEMA, check_raw, keys_of

__all__ = ["SCHEMA", "Key", "Table", "check_raw", "check_design", "estimate_3d_unknowns",
           "reference", "keys_of", "MAX_3D_UNKNOWNS"]
