"""The rendered view of the drive: cmd.xml's visuals change no physics; spa-mj render and model.png.

* The engines step cmd.xml stripped of its visual geometry (geoms, mocap
  bodies, lights, camera: ``physics_text``); run beside the full model (the
  one rendering builds), the compiled inertias and the closed-loop MuJoCo
  trajectories are bit-identical.
* The poses MuJoCo puts in its scene (``mjv_updateScene``, no GL needed) are
  the recorded angles: the disks' index marks at θ1 and θ2, the gear's carrier
  at θ1/gr, the torsion bar's ends at the spring end and θ2, with the drawn
  twist equal to the deflection MuJoCo's tendon spring acts on.
* The command (in subprocesses, where ``MUJOCO_GL=egl`` is set before MuJoCo is
  imported): frame count = duration x fps for MP4, GIF and WebP; the index
  mark found in the rendered image where the recorded angle puts it; one line
  and exit 2 on bad input and when no GL backend can start (``MUJOCO_GL=osmesa``,
  not installed here); ``model.png`` in a MuJoCo results folder with plots.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from spa_mj.view import render as R
from spa_mj.run.assemble import assemble
from spa_mj.engines import mujoco as E
from spa_mj.engines.mujoco import model as M
from spa_mj.scenario import load_scenario

RUN1 = str(Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml")


def sc_of(*overrides, t_final=0.4):
    return load_scenario(RUN1, ["sim.engine=mujoco", f"sim.t_final={t_final}", f"sim.t_steady={t_final / 2}",
                                *overrides])


# ------------------------------------------------------------------ the physics is unchanged


def test_stripping_leaves_two_bodies_and_nothing_visual():
    full = mujoco.MjModel.from_xml_string(M.model_text())
    bare = mujoco.MjModel.from_xml_string(M.physics_text())
    assert full.ngeom > 100 and full.nmocap >= 5 and full.ncam == 1 and full.nlight >= 1
    assert bare.ngeom == 0 and bare.nmocap == 0 and bare.ncam == 0 and bare.nbody == 3
    assert (full.nq, full.nv, full.nu, full.ntendon) == (bare.nq, bare.nv, bare.nu, bare.ntendon) == (2, 2, 2, 1)
    # every visual geom: no mass, no contacts
    assert np.all(full.geom_contype == 0) and np.all(full.geom_conaffinity == 0)
    mocap = full.body_mocapid >= 0
    assert np.all(full.body_mass[mocap] == 0.0) and np.all(full.body_inertia[mocap] == 0.0)


@pytest.mark.parametrize("overrides", [(), ("plant.backlash=0.004", "plant.drive_friction=0.01"),
                                       ('sim.control_mode="sampled"', "plant.backlash=0.002")])
def test_visual_geometry_changes_no_physics(monkeypatch, overrides):
    """The same closed-loop run on cmd.xml stripped of its visuals (the engine's own) and on all of it: the same bits."""
    sc = sc_of(*overrides)
    bare = E.simulate(assemble(sc))
    monkeypatch.setattr(M, "physics_text", M.model_text)
    full = E.simulate(assemble(sc))
    assert not full.diverged and full.steps == bare.steps > 10000
    for name in ("t", "x", "u", "adaptive", "e"):
        assert np.array_equal(getattr(full, name), getattr(bare, name)), name
    # and the model really was the stripped one
    assert "<geom" in full.extra["model_xml"] and "<geom" not in bare.extra["model_xml"]


def test_compiled_inertia_and_mass_matrix_unchanged():
    plant = sc_of("plant.backlash=0.004").plant.model
    sim = sc_of().sim
    full = M.compile_spec(M.build_spec(plant, sim, visuals=True))
    bare = M.compile_model(plant, sim)
    assert full.ngeom > 100 and bare.ngeom == 0
    models = [full, bare]
    for name in ("drive", "load"):
        assert np.array_equal(full.body(name).inertia, bare.body(name).inertia)
        assert full.body(name).mass[0] == bare.body(name).mass[0] == 1.0
    out = []
    for m in models:
        d = mujoco.MjData(m)
        M.set_state(m, d, [0.3, 1.0, -0.7, 4.0])
        mujoco.mj_forward(m, d)
        full_m = np.zeros((2, 2))
        mujoco.mj_fullM(m, d, full_m)
        out.append((full_m, np.array(d.qacc), np.array(d.qfrc_spring)))
    for a, b in zip(*out):
        assert np.array_equal(a, b)


# ------------------------------------------------------------------ the scene shows the recorded angles


def _scene(m, d):
    scn = mujoco.MjvScene(m, maxgeom=2000)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
    cam.fixedcamid = m.camera(R.CAMERA).id
    mujoco.mjv_updateScene(m, d, mujoco.MjvOption(), None, cam, int(mujoco.mjtCatBit.mjCAT_ALL), scn)
    return {int(scn.geoms[i].objid): scn.geoms[i] for i in range(scn.ngeom)
            if scn.geoms[i].objtype == mujoco.mjtObj.mjOBJ_GEOM}


TOL = 1e-6
"""Angles read back from the scene (rad): MjvGeom poses are single precision."""


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _angle_of(g):
    """A scene geom's position angle about the z axis (rad)."""
    return math.atan2(g.pos[1], g.pos[0])


def _heading(g):
    """A scene geom's rotation about z (rad) from its orientation matrix."""
    mat = np.asarray(g.mat).reshape(3, 3)
    return math.atan2(mat[1, 0], mat[0, 0])


@pytest.mark.parametrize("backlash", [0.0, 0.004])
def test_scene_geoms_sit_at_the_recorded_angles(backlash):
    sc = sc_of(f"plant.backlash={backlash}", t_final=2.0)
    rec = E.simulate(assemble(sc))
    plant = sc.plant.model
    m = R.visual_model(plant)
    d = mujoco.MjData(m)
    ids = {n: m.geom(n).id for n in ("drive_mark", "load_mark", "carrier_arm0", "dog", "jaw_plus", "torsion_bar")}
    k, gr, half = plant.params.k, plant.params.gr, backlash / 2
    vl = m.joint("load").dofadr[0]
    bar = m.geom("torsion_bar")
    lo, span = bar.pos[2] - bar.size[1], 2 * bar.size[1]
    fins = [(m.geom(f"twist{i}_fin").id, (m.body(f"twist{i}").pos[2] - lo) / span) for i in range(5)]
    assert fins[0][1] > 0 and fins[-1][1] < 1
    seen_free = seen_engaged = 0
    for i in np.linspace(0, len(rec.t) - 1, 40).astype(int):
        x = rec.x[i]
        a = R.pose(m, d, x, plant)
        geoms = _scene(m, d)
        th2, th1 = x[0], x[2]
        assert abs(_wrap(_angle_of(geoms[ids["drive_mark"]]) - th1)) < TOL
        assert abs(_wrap(_heading(geoms[ids["drive_mark"]]) - th1)) < TOL
        assert abs(_wrap(_angle_of(geoms[ids["load_mark"]]) - th2)) < TOL
        assert abs(_wrap(_heading(geoms[ids["carrier_arm0"]]) - th1 / gr)) < TOL
        # the torsion bar's fins: from the spring end (within the play of the carrier) to the load
        z = th1 / gr - th2
        dz = math.copysign(max(abs(z) - half, 0.0), z)
        assert abs(a["carrier"] - a["spring_end"]) <= half + 1e-12
        assert abs(_wrap(a["spring_end"] - (th2 + dz))) < 1e-12
        for fin, s in fins:
            assert abs(_wrap(_heading(geoms[fin]) - (th2 + dz * (1 - s)))) < TOL
        # the drawn twist is the deflection MuJoCo's tendon spring acts on (its torque on the load is k dz)
        assert a["twist"] == pytest.approx(dz, abs=1e-15)
        assert d.qfrc_spring[vl] == pytest.approx(k * dz, rel=1e-9, abs=1e-12)
        # the bar's colour follows the twist; the dog between the jaws
        rgba = np.asarray(geoms[ids["torsion_bar"]].rgba)
        if abs(dz) > 0.02:
            assert (rgba[0] > rgba[2]) == (dz > 0)
        dog = _wrap(_heading(geoms[ids["dog"]]) - a["spring_end"])
        jaw = _wrap(_heading(geoms[ids["jaw_plus"]]) - a["spring_end"])
        if backlash == 0.0:
            assert dog == pytest.approx(0.0, abs=TOL)
        else:
            assert dog == pytest.approx(R.GAP_DRAWN * a["gap"] / half, abs=TOL)
            assert jaw == pytest.approx(2 * math.atan(0.003 / 0.014) + R.GAP_DRAWN, abs=TOL)
            seen_free += abs(z) < half
            seen_engaged += abs(z) > half
    if backlash:
        assert seen_engaged > 0


# ------------------------------------------------------------------ the command (subprocesses)


def spa(*args, env=None, cwd=None):
    e = dict(os.environ)
    e.pop("MUJOCO_GL", None)
    e.pop("PYOPENGL_PLATFORM", None)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "spa_mj.cli", *map(str, args)], capture_output=True, text=True,
                          env=e, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A 3 s MuJoCo run of paper run 1 with backlash, written without plots."""
    out = tmp_path_factory.mktemp("render") / "run"
    p = spa("simulate", RUN1, "--engine", "mujoco", "--set", "sim.t_final=3", "--set", "sim.t_steady=1.5",
            "--set", "plant.backlash=0.004", "--no-plots", "--out", out)
    assert p.returncode == 0, p.stderr
    return out


def _one_line_exit_2(p):
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("spa-mj: error: ") and "Traceback" not in p.stderr
    return p.stderr


def _leftovers(folder: Path):
    return sorted(f.name for f in folder.iterdir() if "spa-mj-tmp" in f.name)


@pytest.mark.parametrize("ext, fps", [(".gif", 12), (".webp", 7), (".mp4", 10)])
def test_frame_count_is_duration_times_fps(run_dir, tmp_path, ext, fps):
    out = tmp_path / f"clip{ext}"
    p = spa("render", run_dir, "--out", out, "--fps", fps, "--width", 160, "--height", 120, "--overlay")
    assert p.returncode == 0, p.stderr
    with np.load(run_dir / "trajectory.npz") as z:
        duration = float(z["t"][-1] - z["t"][0])
    expected = round(duration * fps)
    if ext == ".mp4":
        import imageio_ffmpeg

        n, secs = imageio_ffmpeg.count_frames_and_secs(str(out))
        assert secs == pytest.approx(duration, abs=1.5 / fps)
    else:
        from PIL import Image

        with Image.open(out) as im:
            n = im.n_frames
            assert im.size == (160, 120)
            total = 0
            for k in range(n):  # the delays add up to the clip's duration (to one GIF tick)
                im.seek(k)
                im.load()
                total += im.info["duration"]
        assert total == pytest.approx(1000.0 * n / fps, abs=10)
    assert n == expected == round(3.0 * fps)
    assert f"({expected} frames" in p.stdout and _leftovers(tmp_path) == []


def test_default_out_joins_the_run_manifest_and_a_rerun_replaces_it(run_dir):
    out = run_dir / "drive.mp4"
    for _ in range(2):  # the second time replaces the tool's own earlier file
        p = spa("render", run_dir, "--fps", 5, "--width", 128, "--height", 96)
        assert p.returncode == 0, p.stderr
        assert out.stat().st_size > 0
        assert "drive.mp4" in json.loads((run_dir / "manifest.json").read_text())["files"]
    assert _leftovers(run_dir) == []


def test_rendered_load_mark_is_where_the_recorded_angle_puts_it(run_dir, tmp_path):
    """Frames rendered from a camera above the load disk: the mark's image angle is θ2 (to 3 degrees)."""
    script = r"""
import json, sys
import mujoco, numpy as np
from spa_mj.view import render as R
replay = R.load_replay(sys.argv[1])
m = R.visual_model(replay.scenario.plant.model, 240, 240)
d = mujoco.MjData(m)
poser = R.Poser(m, replay.scenario.plant.model.params.gr, replay.scenario.plant.model.backlash)
r = mujoco.Renderer(m, 240, 240)
cam = mujoco.MjvCamera(); cam.type = mujoco.mjtCamera.mjCAMERA_FREE
cam.lookat[:] = [0, 0, 0.3]; cam.distance = 0.6; cam.elevation = -90.0; cam.azimuth = 90.0
out = []
for k in np.linspace(0, len(replay.t) - 1, 6).astype(int):
    poser.apply(d, replay.x[k])
    r.update_scene(d, camera=cam)
    img = r.render()
    yy, xx = np.mgrid[0:240, 0:240]
    rad = np.hypot(yy - 119.5, xx - 119.5)
    near = np.all(np.abs(img.astype(int) - 247) <= 10, axis=2) & (rad > 35) & (rad < 72)
    rows, cols = np.nonzero(near)
    out.append([float(replay.x[k, 0]), float(rows.mean()), float(cols.mean()), int(near.sum())])
print(json.dumps(out))
"""
    env = dict(os.environ, MUJOCO_GL="egl")
    p = subprocess.run([sys.executable, "-c", script, str(run_dir)], capture_output=True, text=True, env=env,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = json.loads(p.stdout)
    angles = []
    for th2, r, c, n in rows:
        assert n > 20  # the mark is seen
        # top view, azimuth 90: image right = +x, image up = +y
        seen = math.atan2(-(r - 119.5), c - 119.5)
        assert abs(_wrap(seen - th2)) < math.radians(3), (th2, seen)
        angles.append(th2)
    assert max(angles) - min(angles) > 0.6  # the frames show different angles


def test_no_gl_backend_is_refused_in_one_line(run_dir, tmp_path):
    out = tmp_path / "x.gif"
    err = _one_line_exit_2(spa("render", run_dir, "--out", out, env={"MUJOCO_GL": "osmesa"}))
    assert "OpenGL" in err and "osmesa" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_an_unknown_gl_backend_is_refused_in_one_line(run_dir, tmp_path):
    err = _one_line_exit_2(spa("render", run_dir, "--out", tmp_path / "x.gif", env={"MUJOCO_GL": "vulkan"}))
    assert "MUJOCO_GL='vulkan'" in err and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, words", [
    (["{missing}"], "no such results folder"),
    (["{tmp}"], "holds no trajectory.npz"),
    (["{run}", "--out", "{tmp}/clip.avi"], "unknown extension '.avi'"),
    (["{run}", "--out", "{tmp}/clip"], "unknown extension '(none)'"),
    (["{run}", "--fps", "1000"], "--fps"),
    (["{run}", "--fps", "0"], "--fps"),
    (["{run}", "--width", "100000"], "--width"),
    (["{run}", "--height", "x"], "--height"),
    (["{run}", "--width", "161", "--out", "{tmp}/a.mp4"], "even width and height"),
    (["{run}", "--out", "{tmp}/nofolder/a.gif"], "does not exist"),
    (["{run}", "--out", "{tmp}/user.gif"], "refusing to replace it"),
    (["{run}", "--fps", "60", "--width", "1920", "--height", "1080", "--out", "{tmp}/big.gif"], "too large"),
])
def test_bad_input_is_one_line_exit_2(run_dir, tmp_path, args, words):
    (tmp_path / "user.gif").write_bytes(b"the user's own file")
    before = sorted(p.name for p in tmp_path.iterdir())
    fill = {"missing": tmp_path / "missing", "tmp": tmp_path, "run": run_dir}
    err = _one_line_exit_2(spa("render", *(a.format(**fill) for a in args)))
    assert words in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert (tmp_path / "user.gif").read_bytes() == b"the user's own file"


def test_frames_over_the_limit_are_refused(run_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(R, "MAX_FRAMES", 10)
    with pytest.raises(R.RenderError, match="more than 10"):
        R._check_out(tmp_path / "a.mp4", run_dir, 64, 64, 11)


def test_model_png_in_a_mujoco_folder_with_plots(tmp_path):
    out = tmp_path / "run"
    p = spa("simulate", RUN1, "--engine", "mujoco", "--set", "sim.t_final=0.2", "--set", "sim.t_steady=0.1",
            "--out", out)
    assert p.returncode == 0, p.stderr
    from PIL import Image

    with Image.open(out / "model.png") as im:
        img = np.asarray(im.convert("RGB"))
    assert img.shape == (480, 640, 3) and img.std() > 20  # a picture, not a blank frame
    man = json.loads((out / "manifest.json").read_text())
    assert "model.png" in man["files"] and "tracking.png" in man["files"]
    assert "model_png_skipped" not in json.loads((out / "metrics.json").read_text())


def test_without_gl_the_folder_is_written_and_the_skip_recorded(tmp_path):
    out = tmp_path / "run"
    p = spa("simulate", RUN1, "--engine", "mujoco", "--set", "sim.t_final=0.2", "--set", "sim.t_steady=0.1",
            "--out", out, env={"MUJOCO_GL": "osmesa"})
    assert p.returncode == 0, p.stderr
    assert not (out / "model.png").exists() and (out / "tracking.png").exists()
    doc = json.loads((out / "metrics.json").read_text())
    assert "OpenGL" in doc["model_png_skipped"]
    assert sorted(f.name for f in out.iterdir() if f.name != "manifest.json") == \
        sorted(json.loads((out / "manifest.json").read_text())["files"])


def test_analytic_folders_get_no_model_png_but_replay(tmp_path):
    """An analytic run's state is the same state: it replays into the model as well."""
    out = tmp_path / "run"
    p = spa("simulate", RUN1, "--set", "sim.t_final=0.5", "--set", "sim.t_steady=0.25", "--out", out)
    assert p.returncode == 0, p.stderr
    assert (out / "tracking.png").exists() and not (out / "model.png").exists()
    p = spa("render", out, "--out", tmp_path / "a.gif", "--fps", 8, "--width", 96, "--height", 72)
    assert p.returncode == 0, p.stderr
    from PIL import Image

    with Image.open(tmp_path / "a.gif") as im:
        assert im.n_frames == 4
