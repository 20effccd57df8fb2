"""The README's Python example runs as printed, and its design-file example loads."""
import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(capsys):
    code = re.search(r"```python\n(.*?)```", README.read_text(), re.S).group(1)
    ns = {}
    exec(compile(code, "README example", "exec"), ns)
    r = ns["r"]
    assert r.converged and r.forces.shape == (4, 3)
    assert np.abs(r.forces.sum(axis=0)).max() < 1e-6 * np.abs(r.forces).max()   # Newton's third law


def test_readme_design_file_example_loads(tmp_path):
    from magflex.design.designfile import load_design

    block = re.search(r"```toml\n# examples/row4.toml\n(.*?)```", README.read_text(), re.S).group(1)
    f = tmp_path / "row4.toml"
    f.write_text(block)
    d = load_design(f)
    assert len(d.particles) == 4 and np.isclose(d.field.B0, 0.1)
