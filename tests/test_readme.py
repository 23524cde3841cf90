"""The README's examples run: every ```python block, and every `rotclean ...` line of the
```sh blocks (through click's CliRunner) with the exit code written under it (`# exit N`)."""
from __future__ import annotations

import re
import shlex

import pytest

from helpers import ROOT
from helpers.cli import run

README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCKS = re.findall(r"```(\w+)\n(.*?)```", README, flags=re.S)
PYTHON = [code for lang, code in BLOCKS if lang == "python"]
SHELL = [code for lang, code in BLOCKS if lang == "sh"]


def _commands():
    """``(argv, expected_exit)`` for every rotclean line followed by a ``# exit N`` line."""
    out = []
    for block in SHELL:
        lines = [ln.strip() for ln in block.splitlines()]
        for i, ln in enumerate(lines):
            if not ln.startswith("rotclean "):
                continue
            nxt = lines[i + 1] if i + 1 < len(lines) else ""
            m = re.match(r"# exit (\d)", nxt)
            assert m, f"README: {ln!r} needs an '# exit N' line under it"
            out.append((shlex.split(ln)[1:], int(m.group(1))))
    return out


@pytest.fixture
def in_repo_copy(tmp_path, monkeypatch):
    """Run from a folder that sees the repo's samples/ but writes into its own out/."""
    (tmp_path / "samples").symlink_to(ROOT / "samples")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_readme_starts_with_the_two_setup_commands():
    first = SHELL[0].splitlines()
    assert first[0].startswith("make demo") and first[1].startswith("make test")
    assert README.index("make demo") < README.index("## Install")


def test_readme_has_examples():
    assert len(PYTHON) >= 2 and len(_commands()) >= 5


@pytest.mark.parametrize("i", range(len(PYTHON)))
def test_readme_python_block_runs(i, in_repo_copy):
    exec(compile(PYTHON[i], f"README.md python block {i}", "exec"), {"__name__": "readme"})


def test_readme_tour_runs_in_order_with_the_documented_exit_codes(in_repo_copy):
    for argv, code in _commands():
        res = run(*argv)
        assert res.exit_code == code, (argv, res.stdout, res.stderr)
    png = in_repo_copy / "out" / "tour" / "AnimatedTriangle.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_readme_inspect_sample_output_is_what_inspect_prints(in_repo_copy):
    shown = re.search(r"```\n(samples/usd/AnimatedTriangle.*?)```", README, flags=re.S).group(1)
    res = run("inspect", "samples/usd/AnimatedTriangle/AnimatedTriangle.usdz")
    table = [ln for ln in shown.splitlines() if not ln.startswith("rotclean:")]
    assert res.stdout.splitlines() == table
