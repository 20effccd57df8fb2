"""The README's Python examples run as printed, and its design-file example loads."""
import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_readme_magnetics_example_runs():
    ns = {}
    exec(compile(python_blocks()[0], "README example 1", "exec"), ns)
    r = ns["r"]
    assert r.converged and r.forces.shape == (4, 3)
    assert np.abs(r.forces.sum(axis=0)).max() < 1e-12 * np.abs(r.forces).max()   # Newton's third law


def test_readme_deformation_example_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)            # it writes to out/
    ns = {}
    exec(compile(python_blocks()[1], "README example 2", "exec"), ns)
    s, path = ns["summary"], ns["path"]
    assert s["converged"] and path.converged
    angles = [st["bending_angle"] for st in s["steps"]]
    assert abs(angles[0]) < 1e-12 and 0 < angles[1] < angles[2] < angles[3]     # bends with the field
    assert (tmp_path / "out" / "bending" / "steps.json").exists()
    # the stable law has the paper law's G: at these small strains the two agree closely
    stable = [p.observables["bending_angle"] for p in path.loading]
    np.testing.assert_allclose(stable[1:], angles[1:], rtol=0.03)


def test_readme_design_file_example_loads(tmp_path):
    from magflex.design.designfile import load_design

    block = re.search(r"```toml\n# examples/row4.toml\n(.*?)```", README.read_text(), re.S).group(1)
    f = tmp_path / "row4.toml"
    f.write_text(block)
    d = load_design(f)
    assert len(d.particles) == 4 and np.isclose(d.field.B0, 0.1, rtol=1e-15)


def test_readme_robot_example_runs(capsys):
    ns = {}
    exec(compile(python_blocks()[2], "README example 3", "exec"), ns)
    path, net = ns["path"], ns["net"]
    assert path.converged
    o = [p.observables for p in path.loading]
    assert o[-1]["opening"] < o[0]["opening"]             # the jaws close
    assert o[-1]["grip_force"] > 0 and o[0]["grip_force"] == 0.0
    q = path.loading[-1].q      # jaws behind the bead's equator: nothing holds it outwards
    assert net.contact.hold_force(q, [1, 0]) == 0.0
    assert 0 < net.contact.hold_force(q, [-1, 0]) < 2 * o[-1]["grip_force"]
