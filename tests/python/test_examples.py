"""The README's Python real-data section (examples/walking.py) runs as written and prints what
the README shows, which is also what the command line's segmentation there shows."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO

if os.environ.get("HMMLFM_REQUIRE_SHARED") == "1":
    import matplotlib  # noqa: F401  (CI installs it: scripts/test-python)
else:
    pytest.importorskip("matplotlib", reason="examples/walking.py draws with matplotlib")


def _readme_block_after(marker):
    """The first ```text block after the line containing `marker`."""
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    start = readme.index(marker)
    block = readme.index("```text\n", start) + len("```text\n")
    return readme[block : readme.index("```", block)].splitlines()


def test_walking_example_prints_the_readme_output_and_draws_the_figure(tmp_path):
    out = tmp_path / "walking_states.png"
    run = subprocess.run(
        [sys.executable, "examples/walking.py", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert run.returncode == 0, run.stderr
    printed = run.stdout.splitlines()

    # Every line the README shows (apart from "…") is printed, in order.
    shown = _readme_block_after("python examples/walking.py")
    shown = [line.replace("walking_states.png", str(out)) for line in shown if line != "…"]
    it = iter(printed)
    for line in shown:
        assert any(p == line for p in it), f"README line {line!r} not printed in order:\n{run.stdout}"

    # The per-trial state strings equal the command line's in the README's CLI section.
    cli = {}
    for line in _readme_block_after("The `state` column of each trial"):
        for trial, states in re.findall(r"(07_\d\d) ([0-9]+)", line):
            cli[trial] = states
    python = dict(line.split() for line in printed if re.match(r"07_\d\d [0-9]+$", line))
    assert len(cli) == 9 and python == cli
    assert set("".join(python.values())) == {"0", "1", "2"}, "every state used"

    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_the_python_readme_prediction_example_runs_and_covers_the_truth(tmp_path, monkeypatch):
    """crates/py/README.md's matplotlib example, run as written (from the repository root,
    the figure redirected to a temporary folder)."""
    import matplotlib

    matplotlib.use("Agg")
    text = (REPO / "crates" / "py" / "README.md").read_text(encoding="utf-8")
    start = text.index("**Predicting a missing output**")
    block = text.index("```python\n", start) + len("```python\n")
    code = text[block : text.index("```", block)]
    assert len(code.strip().splitlines()) <= 10, "the README promises a ten-line example"
    monkeypatch.chdir(REPO)
    code = code.replace('plt.savefig("y3.png")', f'plt.savefig({str(tmp_path / "y3.png")!r})')
    scope = {}
    exec(compile(code, "crates/py/README.md", "exec"), scope)
    with open(tmp_path / "y3.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    m, sd, Y = scope["m"], scope["sd"], scope["Y"]
    inside = abs(Y[1 : len(m), 3] - m[1:]) <= 2 * sd[1:]
    assert inside.mean() >= 0.85, "the ± 2 sd band covers the model's own data"
    # and it is informative: far narrower than the range of the output
    assert np.median(4 * sd[1:]) < 0.5 * np.ptp(Y[:, 3])
