"""The pytest plugin: ``pytest --spa-mj`` collects ``validate_*.toml`` files as tests.

Registered through the ``pytest11`` entry point ``spa_mj``, so it is loaded
whenever spa_mj is installed, and does nothing unless ``--spa-mj`` is given.

* Each ``[[case]]`` gives one test per engine, ``FILE::case[analytic]`` and
  ``FILE::case[mujoco]``, and one ``FILE::case[agree]`` when it has ``agree``.
  They select with ``-k`` and carry the markers ``analytic`` / ``mujoco``
  (the agreement test both) and the controller kind (``spa``, ``full_rbf``,
  ``lqr``, ``pid``, ``ideal``, ...), registered here: ``-m mujoco``, ``-m
  "spa and not mujoco"``. ``-x``, ``--lf`` and ``--junitxml`` work as for any test.
* A bad validation file is a collection error of one line (pytest exits 2).
* A failure's report is the failed checks (metric, condition, measured value,
  margin), the results folder and the status line; no traceback.
* The results folders go under pytest's temporary folder
  (``<basetemp>/spa-mj0/<file>/<case>/<engine>``), or under ``--spa-mj-out DIR``.
* ``--spa-mj-update-baseline`` writes the cases' baseline files instead of
  checking them.
* pytest-xdist (``-n N``) is supported: every test is independent and writes
  its own folders (an agreement test on a worker that did not run the case
  reruns both engines into ``<case>/agree-<engine>``). ``--spa-mj-update-baseline``
  is refused with ``-n`` (two workers would write one baseline file).
"""

from __future__ import annotations

from pathlib import Path

import pytest

__all__ = ["ValidationFile", "ValidationItem"]

_SESSION = pytest.StashKey[dict]()


def pytest_addoption(parser) -> None:
    group = parser.getgroup("spa-mj", "spa-mj validation suites (docs/validation.md)")
    group.addoption("--spa-mj", action="store_true", dest="spa_mj",
                    help="collect validate_*.toml files as tests, one per case and engine")
    group.addoption("--spa-mj-out", metavar="DIR", dest="spa_mj_out", default=None,
                    help="root of the runs' results folders (default: under pytest's temporary folder)")
    group.addoption("--spa-mj-update-baseline", action="store_true", dest="spa_mj_update_baseline",
                    help="write the cases' baseline files instead of checking them")


def _markers(config, kinds) -> None:
    known = config.stash[_SESSION]["markers"]
    for kind in kinds:
        if kind not in known:
            known.add(kind)
            config.addinivalue_line("markers", f"{kind}: spa-mj validation tests of controller.kind = {kind!r}")


def pytest_configure(config) -> None:
    if not config.getoption("spa_mj", False):
        return
    if config.getoption("spa_mj_update_baseline") and _workers(config):
        raise pytest.UsageError("--spa-mj-update-baseline cannot be used with pytest-xdist (-n): "
                                "update the baselines in one process")
    out = config.getoption("spa_mj_out")
    if out is not None:
        out = Path(config.invocation_params.dir, out)
        if out.exists() and not out.is_dir():
            raise pytest.UsageError(f"--spa-mj-out {out}: is a file, not a folder")
    config.stash[_SESSION] = {"session": None, "out": out, "markers": set()}
    for engine in ("analytic", "mujoco"):
        config.addinivalue_line("markers", f"{engine}: spa-mj validation tests run on the {engine} engine")
    from spa_mj.controllers import CONTROLLERS

    _markers(config, CONTROLLERS.kinds())


def _workers(config) -> bool:
    n = getattr(config.option, "numprocesses", None)
    return bool(n) and n != 0


def pytest_collect_file(file_path: Path, parent):
    if not parent.config.getoption("spa_mj", False):
        return None
    from spa_mj.validation.spec import is_validation_file

    if is_validation_file(file_path):
        return ValidationFile.from_parent(parent, path=file_path)
    return None


def pytest_collection_modifyitems(session, config, items) -> None:
    if not config.getoption("spa_mj", False):
        return
    state = config.stash[_SESSION]
    ours = [i for i in items if isinstance(i, ValidationItem)]
    state["files"] = sorted({str(i.path) for i in ours})
    if state["out"] is not None and ours:  # a bad --spa-mj-out is refused before any run
        problem = _session(config).preflight(i.unit for i in ours)
        if problem:
            raise pytest.UsageError(f"--spa-mj-out: {problem}")


def _session(config):
    """The run session of this process, made at its first test (its results root under basetemp)."""
    state = config.stash[_SESSION]
    if state["session"] is None:
        from spa_mj.validation.evaluate import Session

        root = state["out"]
        if root is None:
            root = config._tmp_path_factory.mktemp("spa-mj", numbered=True)
        s = Session(root, update_baseline=config.getoption("spa_mj_update_baseline"))
        s.set_files(state.get("files", ()))
        state["session"] = s
    return state["session"]


class ValidationFile(pytest.File):
    """A ``validate_*.toml`` file: its cases' units as items."""

    def collect(self):
        from spa_mj.infra.errors import ScenarioError
        from spa_mj.validation.spec import load_file, units

        try:
            cases = load_file(self.path)
        except ScenarioError as exc:  # one line; pytest shows it without a traceback
            raise self.CollectError(str(exc)) from None
        for unit in units(cases):
            # the id as a string: pytest >= 9 parses "case[engine]" as a name with parameters, as it
            # does for the ids --lf reads back from its cache
            item = ValidationItem.from_parent(self, name=unit.name, unit=unit, nodeid=f"{self.nodeid}::{unit.name}")
            engines = [unit.engine] if unit.engine else list(unit.case.engines)
            kinds = sorted({k for e in engines for k in unit.case.kinds.get(e, ())})
            _markers(self.config, kinds)
            for m in [*engines, *kinds]:
                item.add_marker(m)
            yield item


class ValidationFailure(Exception):
    """A unit that did not pass: carries its outcome."""

    def __init__(self, outcome):
        super().__init__(outcome.summary())
        self.outcome = outcome


class ValidationItem(pytest.Item):
    """One unit: a case on one engine, or its agreement check."""

    def __init__(self, *, unit, **kwargs):
        super().__init__(**kwargs)
        self.unit = unit

    def runtest(self) -> None:
        outcome = _session(self.config).run(self.unit)
        folder = outcome.folder
        if folder is not None:
            self.user_properties.append(("results", str(folder)))
        for note in outcome.notes:
            self.user_properties.append(("note", note))
        if not outcome.passed:
            raise ValidationFailure(outcome)

    def repr_failure(self, excinfo, style=None):
        if isinstance(excinfo.value, ValidationFailure):
            return "\n".join(excinfo.value.outcome.report_lines())
        return super().repr_failure(excinfo, style=style)

    def reportinfo(self):
        return self.path, None, self.name
