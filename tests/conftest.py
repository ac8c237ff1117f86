"""Shared fixtures: scenarios built from the paper's defaults with overrides.

Every test runs in a fresh empty working directory (:func:`_fresh_cwd`): a test
that finds a repository file through the working directory fails wherever it
runs, and nothing a test writes by default (``results/``, a MuJoCo log) can
land in the checkout. Repository files are found from ``__file__``
(:data:`REPO`).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

from spa_mj.run.assemble import assemble  # noqa: E402
from spa_mj.engines.analytic import simulate as simulate_analytic  # noqa: E402
from spa_mj.scenario import load_scenario  # noqa: E402


#: The repository root, found from this file (never from the working directory).
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _fresh_cwd(tmp_path_factory, monkeypatch):
    """Run the test in an empty directory of its own (not its ``tmp_path``)."""
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))


def scenario(*overrides: str):
    """The paper's defaults with ``--set``-style overrides."""
    return load_scenario(None, list(overrides))


def run_analytic(*overrides: str):
    """Assemble and run a scenario on the analytic engine; returns (assembly, record)."""
    a = assemble(scenario(*overrides))
    return a, simulate_analytic(a)


@pytest.fixture(scope="session")
def run1_engaged():
    """The paper's run 1 (eps, eta, gamma) = (0.1, 10, 10), engaged preset, 20 s."""
    return run_analytic("controller.rbf.input_scale=auto")


@pytest.fixture(scope="session")
def run1_literal():
    """The paper's run 1 with the literal (unscaled) preset, 20 s."""
    return run_analytic("controller.rbf.input_scale=literal")


def untimed(doc):
    """A metrics document without its timings (every key ending in ``time_s``, nested ones too):
    the only entries two runs of the same scenario may differ in."""
    if isinstance(doc, list):
        return [untimed(v) for v in doc]
    if isinstance(doc, dict):
        return {k: untimed(v) for k, v in doc.items() if not k.endswith("time_s")}
    return doc
