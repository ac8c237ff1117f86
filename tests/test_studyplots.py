"""Study figures: what each design draws, the heatmap's numbers, marked failures, atomic files."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spa_mj.run import outputs
from spa_mj.studies.studyplots import build_study_figure, key_unit, write_study_figures

B = [0.0, 0.002, 0.01]
F = [0.0, 0.01, 0.05, 0.1]
GRID = {"kind": "grid", "keys": ["plant.backlash", "plant.drive_friction"],
        "values": {"plant.backlash": B, "plant.drive_friction": F}}


def _grid_rows():
    """12 rows in the grid's order; metrics from a smooth function; one diverged, one failed."""
    rows = []
    for i, (b, f) in enumerate((b, f) for b in B for f in F):
        rows.append({"index": i, "plant.backlash": b, "plant.drive_friction": f, "status": "ok",
                     "rms_error_ss": 0.01 + 3.0 * b + 0.1 * f * f + 1e-4 * i, "max_abs_u": 1.0 + i,
                     "diverged_at": None})
    rows[5].update(status="diverged", rms_error_ss=None, max_abs_u=None, diverged_at=2.5)
    rows[10].update(status="failed", rms_error_ss=None, max_abs_u=None, error="RuntimeError: boom")
    return rows


def _close(fig):
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_heatmap_cells_show_the_rows_values_and_mark_failures():
    rows = _grid_rows()
    fig, ax = build_study_figure(rows, GRID, "rms_error_ss")
    try:
        texts = {(round(t.get_position()[1]), round(t.get_position()[0])): t.get_text() for t in ax.texts}
        assert len(texts) == len(B) * len(F)
        for r in rows:
            a, b = B.index(r["plant.backlash"]), F.index(r["plant.drive_friction"])
            text = texts[(a, b)]
            if r["status"] == "ok":
                assert float(text) == pytest.approx(r["rms_error_ss"], rel=5e-3)
                assert text == f"{r['rms_error_ss']:.3g}"
            elif r["status"] == "diverged":
                assert text.startswith("div") and "2.5" in text
            else:
                assert text == "fail"
        hatched = [p for p in ax.patches if p.get_hatch()]
        corners = sorted((round(p.get_y() + 0.5), round(p.get_x() + 0.5)) for p in hatched)
        assert corners == sorted([divmod(5, len(F)), divmod(10, len(F))])
        assert ax.get_xlabel() == "plant.drive_friction (N m)"
        assert ax.get_ylabel() == "plant.backlash (rad)"
        assert [t.get_text() for t in ax.get_yticklabels()] == [f"{v:.4g}" for v in B]
        # the image holds the ok values and nothing for the two marked cells
        img = ax.images[0].get_array()
        assert np.ma.is_masked(img[divmod(5, len(F))]) and np.ma.is_masked(img[divmod(10, len(F))])
        assert float(img[0, 0]) == rows[0]["rms_error_ss"]
        assert "12 points: 10 ok, 1 diverged, 1 failed" in fig._suptitle.get_text()
    finally:
        _close(fig)


def test_heatmap_places_rows_by_value_when_given_out_of_order():
    rows = _grid_rows()
    shuffled = [dict(r, index=None) for r in reversed(rows)]
    fig, ax = build_study_figure(shuffled, GRID, "max_abs_u")
    try:
        texts = {(round(t.get_position()[1]), round(t.get_position()[0])): t.get_text() for t in ax.texts}
        for r in rows:
            if r["status"] == "ok":
                assert texts[(B.index(r["plant.backlash"]), F.index(r["plant.drive_friction"]))] == \
                    f"{r['max_abs_u']:.3g}"
    finally:
        _close(fig)


def test_write_study_figures_one_png_per_metric_and_no_temporaries(tmp_path):
    rows = _grid_rows()
    paths = write_study_figures(tmp_path, rows, GRID, metrics=("rms_error_ss", "max_abs_u", "iae"))
    assert paths == [tmp_path / f"study_{m}.png" for m in ("rms_error_ss", "max_abs_u", "iae")]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)


def test_a_failed_save_leaves_the_earlier_file_and_no_temporary(tmp_path, monkeypatch):
    rows = _grid_rows()
    (path,) = write_study_figures(tmp_path, rows, GRID)
    before = path.read_bytes()

    def boom(self, *a, **k):
        raise OSError("disk full")

    from matplotlib.figure import Figure

    monkeypatch.setattr(Figure, "savefig", boom)
    with pytest.raises(OSError):
        write_study_figures(tmp_path, rows, GRID)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def _line_rows(values, diverged=()):
    rows = [{"index": i, "plant.backlash": v, "status": "ok", "rms_error_ss": 0.01 + v} for i, v in enumerate(values)]
    for i in diverged:
        rows[i].update(status="diverged", rms_error_ss=None, diverged_at=1.0)
    return rows


def test_one_key_grid_metric_against_the_key_log_x_over_two_decades():
    wide = [1e-4, 1e-3, 1e-2, 1e-1]
    fig, ax = build_study_figure(_line_rows(wide, diverged=(3,)),
                                 {"kind": "grid", "keys": ["plant.backlash"], "values": {"plant.backlash": wide}})
    try:
        assert ax.get_xscale() == "log"
        (line,) = ax.get_lines()
        assert list(line.get_xdata()) == wide[:3]
        assert list(line.get_ydata()) == [0.01 + v for v in wide[:3]]
        marks = [c for c in ax.collections if c.get_label() == "diverged"]
        assert len(marks) == 1 and marks[0].get_offsets()[0][0] == wide[3]
        lo, hi = ax.get_xlim()
        assert lo < wide[0] and hi > wide[3]  # the diverged point is inside the axes
        assert ax.get_xlabel() == "plant.backlash (rad)"
    finally:
        _close(fig)
    narrow = [0.001, 0.002, 0.01]  # one decade: linear
    fig, ax = build_study_figure(_line_rows(narrow),
                                 {"kind": "grid", "keys": ["plant.backlash"], "values": {"plant.backlash": narrow}})
    try:
        assert ax.get_xscale() == "linear"
    finally:
        _close(fig)


def test_one_key_grid_of_tables_uses_category_labels():
    vals = [{"kind": "spa", "eps": 0.1}, {"kind": "lqr"}]
    rows = [{"index": i, "controller": v, "status": "ok", "rms_error_ss": 0.1 * (i + 1)} for i, v in enumerate(vals)]
    fig, ax = build_study_figure(rows, {"kind": "grid", "keys": ["controller"], "values": {"controller": vals}})
    try:
        assert [t.get_text() for t in ax.get_xticklabels()] == ["spa (eps=0.1)", "lqr"]
        assert list(ax.get_lines()[0].get_xdata()) == [0, 1]
    finally:
        _close(fig)


def test_random_study_histogram_and_one_scatter_per_key():
    rng = np.random.default_rng(1)
    rows = [{"index": i, "plant.k": float(k), "plant.Jl": float(j), "status": "ok",
             "rms_error_ss": float(0.01 + abs(k - 8.45) * 0.01)}
            for i, (k, j) in enumerate(zip(rng.uniform(6, 11, 30), rng.uniform(0.25, 0.45, 30), strict=True))]
    rows[3].update(status="diverged", rms_error_ss=None)
    rows[7].update(status="failed", rms_error_ss=None)
    fig, ax = build_study_figure(rows, {"kind": "random", "keys": ["plant.k", "plant.Jl"]})
    try:
        axes = [a for a in fig.axes if a.get_visible()]
        assert len(axes) == 3
        heights = [p.get_height() for p in ax.patches]
        assert sum(heights) == 28  # the ok points, nothing else
        assert "1 diverged, 1 failed not shown" in ax.get_title()
        for a, key in zip(axes[1:], ["plant.k", "plant.Jl"], strict=True):
            assert a.get_xlabel() == _label_for(key)
            ok = [c for c in a.collections if c.get_label() == "ok"][0].get_offsets()
            expect = [(r[key], r["rms_error_ss"]) for r in rows if r["status"] == "ok"]
            assert np.allclose(np.asarray(ok), np.asarray(expect))
            for status in ("diverged", "failed"):
                (mark,) = [c for c in a.collections if c.get_label() == status]
                want = [r[key] for r in rows if r["status"] == status]
                assert list(mark.get_offsets()[:, 0]) == want
    finally:
        _close(fig)


def _label_for(key):
    unit = key_unit(key)
    return f"{key} ({unit})" if unit else key


def test_three_key_grid_one_panel_per_key(tmp_path):
    vals = {"plant.backlash": [0.0, 0.01], "plant.drive_friction": [0.0, 0.1], "sim.control_period": [1e-3, 2e-3]}
    rows = []
    for i, (b, f, c) in enumerate((b, f, c) for b in vals["plant.backlash"] for f in vals["plant.drive_friction"]
                                  for c in vals["sim.control_period"]):
        rows.append({"index": i, "plant.backlash": b, "plant.drive_friction": f, "sim.control_period": c,
                     "status": "ok", "rms_error_ss": 1 + b + f + c})
    (p,) = write_study_figures(tmp_path, rows, {"kind": "grid", "keys": list(vals), "values": vals})
    assert p.is_file()
    fig, _ = build_study_figure(rows, {"kind": "grid", "keys": list(vals), "values": vals})
    try:
        assert [a.get_xlabel() for a in fig.axes if a.get_visible()] == [_label_for(k) for k in vals]
        medians = fig.axes[0].get_lines()[0].get_ydata()
        assert list(medians) == [float(np.median([r["rms_error_ss"] for r in rows if r["plant.backlash"] == b]))
                                 for b in vals["plant.backlash"]]
    finally:
        _close(fig)


def test_key_units_come_from_the_schema():
    from spa_mj.scenario.sections import PlantConfig, SimConfig

    units = {f.name: f.metadata.get("unit") for f in dataclasses.fields(PlantConfig)}
    assert key_unit("plant.backlash") == units["backlash"]
    assert key_unit("plant.drive_friction") == units["drive_friction"]
    assert key_unit("nominal.k") == units["k"]
    sim_units = {f.name: f.metadata.get("unit") for f in dataclasses.fields(SimConfig)}
    assert key_unit("sim.control_period") == sim_units["control_period"]
    assert key_unit("controller") == "" and key_unit("nope.x") == "" and key_unit("plant.nope") == ""


@pytest.mark.parametrize("design", [
    {"kind": "grid", "keys": ["plant.k"]},
    {"kind": "mesh", "keys": ["plant.k"]},
    {"kind": "random", "keys": []},
    "grid",
])
def test_malformed_design_is_refused(design):
    with pytest.raises(ValueError):
        build_study_figure([], design)


def test_metric_name_cannot_escape_the_folder(tmp_path):
    with pytest.raises(ValueError):
        write_study_figures(tmp_path, _grid_rows(), GRID, metrics=("../x",))
    assert not any(tmp_path.iterdir())


def test_no_ok_point_still_draws():
    rows = [dict(r, status="diverged", rms_error_ss=None) for r in _grid_rows()]
    fig, ax = build_study_figure(rows, GRID)
    try:
        assert all(t.get_text().startswith("div") for t in ax.texts)
        assert not math.isnan(ax.get_xlim()[0])
    finally:
        _close(fig)
    assert outputs.unit("rms_error_ss") == "rad"
