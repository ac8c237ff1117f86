"""Shared fixtures: scenarios built from the paper's defaults with overrides."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

from spa_mj.assemble import assemble  # noqa: E402
from spa_mj.engines.analytic import simulate as simulate_analytic  # noqa: E402
from spa_mj.scenario import load_scenario  # noqa: E402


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
