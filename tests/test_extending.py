"""docs/extending.md followed to the letter: a new controller kind is one file and one line.

In a copy of the package (tmp_path), the test writes the file and the line the
doc shows, taken from the doc itself, then does what the doc tells the user:
the lint passes, the doc's two ``spa-mj simulate`` commands run the kind on both
engines (shortened to 0.2 s), ``spa-mj docs --check`` reports docs/scenario.md
out of date until ``spa-mj docs`` rewrites it with the kind's keys, and the
tests that check the kinds and the generated docs pass in the copy.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import REPO

DOC = REPO / "docs" / "extending.md"
SHORT = ["--set", "sim.t_final=0.2", "--set", "sim.t_steady=0.1", "--no-plots"]


def _blocks(text: str) -> list[tuple[str, str, str]]:
    """The fenced code blocks of a markdown text: ``(language, code, the prose before it)``."""
    out, prose, pos = [], "", 0
    for m in re.finditer(r"^```(\w*)\n(.*?)^```$", text, flags=re.M | re.S):
        prose = text[pos:m.start()]
        out.append((m.group(1), m.group(2), prose))
        pos = m.end()
    return out


def _controller_recipe():
    """From docs/extending.md: (module path, module code, the one line, where it goes, commands)."""
    section = DOC.read_text(encoding="utf-8").split("## A controller", 1)[1].split("\n## ", 1)[0]
    blocks = _blocks(section)
    files = [(lang, code) for lang, code, _ in blocks if lang == "python" and code.startswith("# spa_mj/controllers/")]
    assert len(files) == 1, "the doc shows one controller module, its path on its first line"
    path = files[0][1].splitlines()[0][2:].strip()
    lines = [(code.strip(), prose) for lang, code, prose in blocks if lang == "python" and code.count("\n") == 1]
    assert len(lines) == 1 and "spa_mj/controllers/__init__.py" in lines[0][1], "one line for __init__.py"
    shell = [shlex.split(line.split("#", 1)[0]) for lang, code, _ in blocks if lang == "bash"
             for line in code.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    return path, files[0][1], lines[0][0], shell


def _copy_checkout(root: Path) -> None:
    """The package (with its models, as installed), docs, README, tests, lint config and the artefacts the
    generated docs read, without caches."""
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.png")
    shutil.copytree(REPO / "spa_mj", root / "spa_mj", ignore=skip)
    shutil.copytree(REPO / "models", root / "spa_mj" / "models", ignore=skip)
    shutil.copytree(REPO / "docs", root / "docs", ignore=skip)
    shutil.copytree(REPO / "tests", root / "tests", ignore=skip)
    shutil.copy2(REPO / "pyproject.toml", root / "pyproject.toml")
    shutil.copy2(REPO / "README.md", root / "README.md")  # it holds generated sections too
    # the artefacts outside docs/ that generated sections read
    from spa_mj.docs_gen.artefacts import ARTEFACTS
    from spa_mj.studies.comparison_report import ARTEFACT, PILOT

    for rel in {a.path for a in ARTEFACTS.values()} | {ARTEFACT, PILOT}:
        if not rel.startswith("docs/") and (REPO / rel).is_file():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, root / rel)


def _run(argv, root: Path, cwd: Path):
    env = {**os.environ, "PYTHONPATH": str(root), "MPLBACKEND": "Agg"}
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def _spa_mj(args, root, cwd):
    """``spa-mj ARGS`` run from the copy (python -m spa_mj.cli with the copy first on the path)."""
    return _run([sys.executable, "-m", "spa_mj.cli", *args], root, cwd)


@pytest.mark.slow
def test_a_controller_added_as_the_doc_says_runs_lints_and_regenerates_the_docs(tmp_path):
    path, module, line, shell = _controller_recipe()
    root, work = tmp_path / "checkout", tmp_path / "work"
    _copy_checkout(root)
    work.mkdir()
    target = root / path
    assert not target.exists()
    target.write_text(module, encoding="utf-8")
    # the one line, after the shipped kinds' imports
    init = root / "spa_mj" / "controllers" / "__init__.py"
    lines = init.read_text(encoding="utf-8").splitlines(keepends=True)
    last = max(i for i, t in enumerate(lines) if t.startswith(("from .", "from spa_mj.controllers.")))
    lines.insert(last + 1, line + "\n")
    init.write_text("".join(lines), encoding="utf-8")
    kind = re.search(r'CONTROLLERS\.register\("(\w+)"', module).group(1)

    # the lint that CI runs passes with the new file and line
    lint = _run([sys.executable, "-m", "ruff", "check", "."], root, root)
    assert lint.returncode == 0, lint.stdout + lint.stderr

    # the doc's simulate commands, on both engines (shortened; a later --set wins)
    sims = [c for c in shell if c[:2] == ["spa-mj", "simulate"]]
    assert len(sims) == 2 and any("--engine" in c and "mujoco" in c for c in sims)
    for n, cmd in enumerate(sims):
        out = work / f"run{n}"
        r = _spa_mj([*cmd[1:], *SHORT, "--out", str(out)], root, work)
        assert r.returncode == 0 and r.stderr == "", r.stdout + r.stderr
        doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
        assert doc["controller"] == kind and not doc["diverged"] and doc["t_final"] == 0.2
        engine = "mujoco" if "mujoco" in cmd else "analytic"
        assert doc["engine"] == engine
        if engine == "mujoco":  # no compiled kernel: the Python callbacks, and why
            assert doc["callbacks"] == "python" and doc["callbacks_fallback"]

    # the generated docs: out of date, named, until the doc's `spa-mj docs`
    doc_cmds = [c for c in shell if c[:2] == ["spa-mj", "docs"]]
    assert doc_cmds == [["spa-mj", "docs"]]
    before = (root / "docs" / "scenario.md").read_text(encoding="utf-8")
    check = _spa_mj(["docs", "--check"], root, work)
    assert check.returncode == 1 and check.stderr == ""
    assert check.stdout.splitlines()[0].startswith("docs/scenario.md: out of date")
    assert (root / "docs" / "scenario.md").read_text(encoding="utf-8") == before  # --check writes nothing
    write = _spa_mj(doc_cmds[0][1:], root, work)
    assert write.returncode == 0 and write.stdout.splitlines() == ["wrote docs/scenario.md"], write.stdout + write.stderr
    after = (root / "docs" / "scenario.md").read_text(encoding="utf-8")
    assert f'### `kind = "{kind}"`' in after and f'### `kind = "{kind}"`' not in before
    for key in re.findall(r"^    (\w+): float = key\(", module, flags=re.M):
        assert f"| `{key}` |" in after.split(f'### `kind = "{kind}"`', 1)[1]
    again = _spa_mj(["docs", "--check"], root, work)
    assert again.returncode == 0, again.stdout + again.stderr
    assert [q.name for q in (root / "docs").iterdir() if q.name.startswith(".")] == []

    # the tests that listed the kinds, and the generated-docs test, pass in the copy
    t = _run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_registry.py::"
              "test_builtin_kinds_and_unknown_kinds_raise", "tests/test_registry.py::"
              "test_toy_kinds_load_with_their_own_keys", "tests/test_scenario.py::"
              "test_docs_scenario_md_is_generated_from_the_fields"], root, root)
    assert t.returncode == 0 and "3 passed" in t.stdout, t.stdout + t.stderr
