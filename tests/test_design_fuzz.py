"""Property test over mutated design files: one value of examples/row4.toml or
examples/compression.toml is replaced by a wrong type, a wrong unit, NaN, an infinity, a
negative number, an empty list or zero.  Never a traceback: either a valid run (or load),
or exit status 2 / a DesignFileError that names the key path of the mutated value (or a
parent of it, for the cross-field checks)."""
import copy
import json
import math
import re
import tempfile
import time
import tomllib
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings, strategies as st  # noqa: E402

from magflex.cli import main  # noqa: E402
from magflex.design.designfile import load_design  # noqa: E402
from magflex.errors import DesignFileError  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
ROW4 = tomllib.loads((EXAMPLES / "row4.toml").read_text())
COMPRESSION = tomllib.loads((EXAMPLES / "compression.toml").read_text())


# -- TOML out ---------------------------------------------------------------------------
try:
    import tomli_w
except ImportError:      # a small writer for what the mutations produce
    tomli_w = None


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)   # a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + " }" if v else "{}"
    raise TypeError(type(v))


def dumps(d: dict) -> str:
    if tomli_w is not None:
        return tomli_w.dumps(d)
    lines = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"\n[{json.dumps(k)}]")
            lines += [f"{json.dumps(k2)} = {_toml_value(v2)}" for k2, v2 in v.items()]
    return "\n".join(lines) + "\n"


# -- mutations -------------------------------------------------------------------------
def targets(tree, path=()):
    """Paths (tuples of keys and list indices) of every leaf value and every list."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from targets(v, path + (k,))
    else:
        yield path
        if isinstance(tree, list):
            for i, v in enumerate(tree):
                yield from targets(v, path + (i,))


def key_path(path) -> str:
    s = ""
    for p in path:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else p)
    return s


def _is_length(v):
    return isinstance(v, str) and bool(re.search(r"\d\s*(um|mm|m)\s*$", v))


MUTATIONS = {
    "string": lambda v: "abc",
    "table": lambda v: {"x": 1},
    "bool": lambda v: True,
    "list": lambda v: [1, 2],
    "wrong unit": lambda v: "3 T" if _is_length(v) else "100 mm",
    "nan": lambda v: math.nan,
    "inf": lambda v: math.inf,
    "-inf": lambda v: -math.inf,
    "negative": lambda v: (-abs(v) or -1) if isinstance(v, (int, float)) and not isinstance(v, bool)
    else ("-" + v.strip()) if isinstance(v, str) else -1,
    "empty list": lambda v: [],
    "zero": lambda v: 0,
}


def mutated(base, path, how):
    d = copy.deepcopy(base)
    t = d
    for p in path[:-1]:
        t = t[p]
    t[path[-1]] = MUTATIONS[how](t[path[-1]])
    return d


def accepted_paths(path):
    """The mutated key path and its parents ('particles.layout.direction[0]' ->
    'particles.layout.direction', 'particles.layout', 'particles')."""
    return {key_path(path[:n]) for n in range(1, len(path) + 1)}


def names_the_mutation(message: str, err_path: str, path) -> bool:
    return err_path in accepted_paths(path) or key_path(path) in message


def check_error_names(message: str, path):
    m = re.search(r"design file entry '([^']*)'", message)
    assert m, f"no key path in {message!r} (mutated {key_path(path)})"
    assert names_the_mutation(message, m.group(1), path), \
        f"mutated {key_path(path)}, but the error names {m.group(1)!r}: {message}"


SETTINGS = settings(max_examples=60, derandomize=True, deadline=None, database=None)


def test_toml_writer_round_trips():
    for base in (ROW4, COMPRESSION):
        for path in targets(base):
            for how in MUTATIONS:
                d = mutated(base, path, how)
                back = tomllib.loads(dumps(d))
                assert json.dumps(back, sort_keys=True) == json.dumps(d, sort_keys=True)


# -- the property tests --------------------------------------------------------------------
@SETTINGS
@given(path=st.sampled_from(sorted(targets(ROW4), key=key_path)), how=st.sampled_from(sorted(MUTATIONS)))
def test_row4_forces_never_a_traceback(path, how):
    d = mutated(ROW4, path, how)
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "row4.toml"
        f.write_text(dumps(d))
        with _Capture() as cap:
            rc = main(["forces", str(f), "--json"])
    if rc in (0, 3):
        out = json.loads(cap.out)
        assert len(out["forces"]) >= 1
    else:
        assert rc == 2, (key_path(path), how, rc, cap.err)
        check_error_names(cap.err, path)


@SETTINGS
@given(path=st.sampled_from(sorted(targets(COMPRESSION), key=key_path)), how=st.sampled_from(sorted(MUTATIONS)))
def test_compression_load_never_a_traceback(path, how):
    d = mutated(COMPRESSION, path, how)
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "compression.toml"
        f.write_text(dumps(d))
        try:
            load_design(f)
        except DesignFileError as exc:
            check_error_names(str(exc), path)


@pytest.mark.parametrize("base", [ROW4, COMPRESSION], ids=["row4", "compression"])
def test_every_single_mutation_loads_or_names_its_path(base):
    """All mutations of all values (loading only: a few ms each)."""
    from magflex.design.designfile import design_from_dict

    for path in targets(base):
        for how in MUTATIONS:
            try:
                design_from_dict(mutated(base, path, how))
            except DesignFileError as exc:
                check_error_names(str(exc), path)


def test_wide_strip_refused_at_load_within_a_second(tmp_path):
    f = tmp_path / "wide.toml"
    f.write_text((EXAMPLES / "compression.toml").read_text().replace('width = "0.6 mm"', 'width = "100 mm"'))
    t = time.perf_counter()
    with pytest.raises(DesignFileError) as exc:
        load_design(f)
    assert time.perf_counter() - t < 1.0
    assert exc.value.key_path == "matrix.width"
    assert "unknowns" in str(exc.value) and 'matrix.model = "fem"' in str(exc.value)


class _Capture:
    """stdout/stderr of an in-process CLI call (capsys cannot be used inside @given)."""

    def __enter__(self):
        import contextlib
        import io

        self._o, self._e = io.StringIO(), io.StringIO()
        self._stack = contextlib.ExitStack()
        self._stack.enter_context(contextlib.redirect_stdout(self._o))
        self._stack.enter_context(contextlib.redirect_stderr(self._e))
        return self

    def __exit__(self, *exc):
        self._stack.close()
        self.out, self.err = self._o.getvalue(), self._e.getvalue()
        return False
