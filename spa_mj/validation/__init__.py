"""Validation suites: scenarios with acceptance criteria, run as tests (docs/validation.md).

A file ``validate_*.toml`` holds ``[[case]]`` tables, each a scenario (or a
sweep file), the engines to run it on, and conditions on the metrics of the
run (``expect``), between the engines (``agree``) and against an earlier run
(``baseline``). The same cases run under pytest (``pytest --spa-mj``, the
plugin :mod:`spa_mj.validation.plugin`) and without it (``spa-mj check``,
:mod:`spa_mj.validation.check`).

Modules: :mod:`~spa_mj.validation.conditions` (conditions and the metric
names they may name), :mod:`~spa_mj.validation.spec` (the file format and its
checks), :mod:`~spa_mj.validation.runner` (runs through the pipeline of
``spa-mj simulate`` and ``spa-mj sweep``), :mod:`~spa_mj.validation.evaluate`
(one test unit: a case on one engine, or an agreement check, and baselines),
:mod:`~spa_mj.validation.report` (the table, JUnit XML and Markdown). This
package imports nothing heavy at its top level.
"""
