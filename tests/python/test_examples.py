"""The README's Python real-data section (examples/walking.py) runs as written and prints what
the README shows, which is also what the command line's segmentation there shows."""

import os
import re
import subprocess
import sys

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
