"""Real coordinates of real potentials' multipole coefficients and the pair-independent
real kernel of the coplanar multipole operator (the coplanar path of
:mod:`magflex.magnetics.multipole`): layouts (which complex coefficient each real
coordinate is), conversions both ways, and the operator's four cos/sin factor matrices.
Pure functions over arrays, cached per degree."""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import harmonics as hm


def real_layout(n, m, offset=0):
    """Real coordinates of the coefficients (n, m) (a list closed under m -> -m) of a real
    potential, for which a_n,-m = (-1)^m conj(a_nm): first Re a_nm for m >= 0, then
    Im a_nm for m > 0, each in the list's order.

    Returns a dict of arrays over the real coordinates: ``pos`` (index of (n, |m|) in the
    list, plus ``offset``), ``neg`` (of (n, -|m|)), ``sign`` ((-1)^m, 0 for m = 0: the
    order -m is not a second term), ``imag`` (Im rather than Re), ``n``, ``m`` (>= 0);
    ``full`` (the list's length) and ``runs`` ((start, stop, imag): the two blocks)."""
    n, m = np.asarray(n), np.asarray(m)
    idx = {(int(a), int(b)): i for i, (a, b) in enumerate(zip(n, m))}
    re, im = np.nonzero(m >= 0)[0], np.nonzero(m > 0)[0]
    pos = np.concatenate([re, im])
    neg = np.array([idx[(int(n[i]), -int(m[i]))] for i in pos], int).reshape(pos.shape)
    sgn = np.where(m[pos] == 0, 0.0, (-1.0) ** np.abs(m[pos]))
    imag = np.arange(pos.size) >= re.size
    return {"pos": pos + offset, "neg": neg + offset, "sign": sgn, "imag": imag, "n": n[pos],
            "m": m[pos], "full": n.size + offset,
            "runs": [(0, re.size, False), (re.size, pos.size, True)]}


def concat_layouts(a, b):
    """Layout ``a`` followed by ``b`` (whose ``pos`` already carry the offset of a's list)."""
    out = {k: np.concatenate([a[k], b[k]]) for k in ("pos", "neg", "sign", "imag", "n", "m")}
    na = a["pos"].size
    out["full"] = b["full"]
    out["runs"] = a["runs"] + [(i + na, j + na, im) for i, j, im in b["runs"]]
    return out


@lru_cache(maxsize=64)
def parity_layout(L, parity):
    """(packed rows, packed cols, real row layout, real col layout) of the coefficients of
    parity ``parity``: targets of degrees 1..L+1, sources 1..L (see :func:`real_layout`).
    The row layout is the column layout (degrees <= L) followed by that of degree L + 1,
    so the first rows of the operator are the rows of I - B T."""
    n_r, m_r = hm.packed_degrees(L + 1)
    n_c, m_c = hm.packed_degrees(L)
    rows = np.nonzero((n_r + m_r) % 2 == parity)[0]
    cols = np.nonzero((n_c + m_c) % 2 == parity)[0]
    cl = real_layout(n_c[cols], m_c[cols])
    top = n_r[rows] == L + 1
    rl = concat_layouts(cl, real_layout(n_r[rows][top], m_r[rows][top], offset=cols.size))
    return rows, cols, rl, cl


@lru_cache(maxsize=64)
def planar_real_kernel(L, parity):
    """The pair-independent part of the real-form coplanar operator, Q (4, rows, cols).

    A complex entry t e^(-i alpha m_r) C e^(i alpha m_c) (:func:`harmonics.planar_translation_kernel`,
    C real) acting on a real potential, written in the real coordinates (Re/Im of orders
    m >= 0, :func:`real_layout`), is for a target row (k, m_r >= 0) and a source column
    (n, mu >= 0), with D = C[(k, m_r), (n, mu)] and G = (-1)^mu C[(k, m_r), (n, -mu)]
    (the order -mu, absent for mu = 0) and Delta = alpha (mu - m_r), Sigma = alpha (mu + m_r):
    Re row, Re col: cos Delta D + cos Sigma G;  Im row, Re col: sin Delta D - sin Sigma G;
    Re row, Im col: -sin Delta D - sin Sigma G;  Im row, Im col: cos Delta D - cos Sigma G.
    Expanding the angles in cos/sin of alpha m_r and alpha mu gives four products
    cos_r cos_c Q0 + sin_r sin_c Q1 + cos_r sin_c Q2 + sin_r cos_c Q3."""
    rows, cols, rl, cl = parity_layout(L, parity)
    C = hm.planar_translation_kernel(L)[np.ix_(rows, cols)]
    D = C[np.ix_(rl["pos"], cl["pos"])]
    G = cl["sign"][None, :] * C[np.ix_(rl["pos"], cl["neg"])]
    ri, ci = rl["imag"][:, None], cl["imag"][None, :]
    # (Xc, Xs, Yc, Ys): the factors of cos Delta, sin Delta, cos Sigma, sin Sigma
    Xc = np.where(ri == ci, D, 0.0)
    Xs = np.where(ri & ~ci, D, np.where(~ri & ci, -D, 0.0))
    Yc = np.where(~ri & ~ci, G, np.where(ri & ci, -G, 0.0))
    Ys = np.where(ri != ci, -G, 0.0)
    Q = np.stack([Xc + Yc, Xc - Yc, Xs + Ys, Ys - Xs])
    Q.setflags(write=False)
    return Q


def restrict_layout(layout, keep, keep_full):
    """The part ``keep`` of a real layout whose list is cut to ``keep_full`` (a prefix)."""
    out = {k: v[keep] for k, v in layout.items() if k not in ("full", "runs")}
    out["full"] = int(np.count_nonzero(keep_full))
    return out


def to_real(x, layout):
    """Complex coefficients (..., list) of real potentials -> real coordinates (..., R)."""
    v = x[..., layout["pos"]]
    return np.where(layout["imag"], v.imag, v.real)


def from_real(y, layout):
    """Inverse of :func:`to_real`: (..., R) -> complex (..., list), orders m < 0 by symmetry."""
    out = np.zeros(y.shape[:-1] + (layout["full"],), dtype=complex)
    re, im = ~layout["imag"], layout["imag"]
    out[..., layout["pos"][re]] = y[..., re]
    out[..., layout["pos"][im]] += 1j * y[..., im]
    pm = re & (layout["sign"] != 0)                       # m > 0: fill (n, -m)
    out[..., layout["neg"][pm]] = layout["sign"][pm] * np.conj(out[..., layout["pos"][pm]])
    return out
