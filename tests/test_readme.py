"""Every command the README gives runs as written: the cheap ones are run, the others are composed.

``python train.py ...`` and ``python evaluate.py ...`` are composed with ``--cfg job`` (what Hydra would run, without
training), a ``-m`` grid is planned job by job with ``python -m geo_transfer.run.sweeps plan``, ``make`` targets are
checked with ``make -n``; every ``experiment=`` the README names is a config, every link a file.
"""

from __future__ import annotations

import math
import os
import re
import shlex
import subprocess
import sys

import pytest

from conftest import CONF_DIR, ROOT

README = (ROOT / "README.md").read_text()


def readme_commands() -> list[str]:
    """The command lines of the README's ``bash`` blocks, comments stripped."""
    blocks = re.findall(r"```bash\n(.*?)```", README, flags=re.S)
    lines = [line.split("  #")[0].strip() for block in blocks for line in block.splitlines()]
    return [line for line in lines if line]


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "HF_HUB_OFFLINE": "1"})


def test_the_readme_gives_the_two_commands_first():
    assert readme_commands()[:2] == ["make demo", "make test"]
    assert len(README.splitlines()) < 150


@pytest.mark.parametrize("command", readme_commands())
def test_a_readme_command_runs_as_written(command):
    words = shlex.split(command.replace("<run>", "RUN"))
    if words[0] == "make":
        result = _run(["make", "-n", *words[1:]])
    elif words[0] == "tensorboard":
        result = _run([sys.executable, "-m", "tensorboard.main", "--version_tb"])
    elif words[:2] == ["python", "train.py"] and "-m" in words:
        grid = [w for w in words[2:] if w != "-m"]
        result = _run([sys.executable, "-m", "geo_transfer.run.sweeps", "plan", *grid])
        jobs = math.prod(len(w.split("=", 1)[1].split(",")) for w in grid)
        assert f"{jobs} jobs" in result.stdout, result.stdout[-2000:] + result.stderr[-2000:]
    elif words[0] == "python" and words[1] in ("train.py", "evaluate.py"):
        result = _run([sys.executable, *words[1:], "--cfg", "job"])
    else:
        pytest.fail(f"the README gives {command!r}, which this test does not know how to check")
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]


def test_every_experiment_and_link_the_readme_names_exists():
    experiments = set(re.findall(r"`([a-z_]+)`", README.split("## The studies")[1].split("##")[0]))
    named = {e for e in experiments if (CONF_DIR / "experiment" / f"{e}.yaml").exists()}
    table = re.findall(r"\| `(\w+)`(?:, `(\w+)`)? \|", README)
    assert {e for row in table for e in row if e} <= named and len(named) >= 12
    for link in re.findall(r"\]\(([^)#]+)", README):
        assert link.startswith("http") or (ROOT / link).exists(), link
