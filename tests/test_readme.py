"""Every `vehstab` command line of the README's command table, run as written (issue 12).

Rules of expansion, the only liberties taken with the text:

* ``[...]`` optional parts are included;
* ``a | b`` alternatives give one run each, except those that need what a test machine has
  not: a Dask scheduler's address (``--scheduler ADDRESS``, ``tcp://HOST:PORT``; the Dask
  tests start their own cluster) and a QP solver that is not installed (``piqp``);
* placeholders: ``DIR`` is a fresh folder, ``NAME=VALUE`` is ``mu=0.95``.

Each run must exit 0 and write the files its row names (backticked file names).
Install lines (the quickstart's ``pip install ...``) are not run.
"""

from __future__ import annotations

import importlib.util
import itertools
import re
import shlex
from pathlib import Path

import pytest

from vehstab.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"
ROW = re.compile(r"^\| `(vehstab [^`]+)` \| (.*) \|$")
FILE = re.compile(r"`([\w.-]+\.(?:csv|json|md|png|toml))`")
NEEDS_CLUSTER = ("ADDRESS", "tcp://")


def _rows() -> list[tuple[str, str]]:
    return [(m.group(1), m.group(2)) for line in README.read_text().splitlines()
            if (m := ROW.match(line.strip()))]


def _alternatives(group: str) -> list[str]:
    alts = [a.strip() for a in group.split("\\|")]
    keep = [a for a in alts if not any(k in a for k in NEEDS_CLUSTER)
            and not (a == "piqp" and importlib.util.find_spec("piqp") is None)]
    return keep


def expand(cmd: str) -> list[str]:
    """The command lines one README command stands for."""
    parts: list[list[str]] = []
    pos = 0
    for m in re.finditer(r"\[([^\[\]]+)\]", cmd):
        parts.append([cmd[pos:m.start()]])
        inner = m.group(1)
        flag = re.match(r"(--[\w-]+ )(.*)$", inner)  # `[--qp osqp\|piqp]`: one flag, values
        if flag and "\\|" in flag.group(2) and "--" not in flag.group(2):
            alts = [flag.group(1) + a for a in _alternatives(flag.group(2))]
        else:
            alts = None
        alts = alts if alts is not None else _alternatives(inner) if "\\|" in inner else (
            [] if any(k in inner for k in NEEDS_CLUSTER) else [inner])
        parts.append(alts or [""])
        pos = m.end()
    parts.append([cmd[pos:]])
    out = []
    for combo in itertools.product(*parts):
        line = "".join(combo)
        # bare alternatives outside brackets: `ltv\|ltv-noregion\|nmpc\|driver`
        words = line.split()
        choices = [_alternatives(w) if "\\|" in w else [w] for w in words]
        for pick in itertools.product(*choices):
            out.append(" ".join(pick).replace("NAME=VALUE", "mu=0.95"))
    return out


CASES = [(line, desc) for cmd, desc in _rows() for line in expand(cmd)]


def test_the_table_is_read():
    """The parser sees the table: every subcommand of the command line appears."""
    seen = {line.split()[1] for line, _ in CASES}
    assert seen >= {"simulate", "params", "equilibria", "bifurcation", "phase", "sweep",
                    "region", "verify", "mpc", "basin"}, seen
    assert not any("[" in line or "\\|" in line for line, _ in CASES)


@pytest.mark.slow
@pytest.mark.parametrize("line, desc", CASES, ids=[c[0][8:60] for c in CASES])
def test_readme_command_runs_as_written(line, desc, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "DIR"
    argv = [str(out) if w == "DIR" else w for w in shlex.split(line)[1:]]
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 0, (line, captured.err[-2000:])
    if "DIR" in line:
        written = {p.name for p in out.rglob("*")}
        missing = [f for f in FILE.findall(desc) if f not in written]
        assert not missing, (line, missing, sorted(written)[:30])
