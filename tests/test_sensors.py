"""The sensor layer (``[sensor]``): encoders, held noise, delay, differenced velocities.

Checked against the definitions in spa_mj/model/sensors.py and docs/drive.md, from
the tape: the controller's measurement is recomputed independently from the
true states the record holds. The native callbacks quantise in the kernel
(bit-identical to the Python callbacks); noise in continuous mode falls back
to the Python callbacks with the reason recorded.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from spa_mj.run.assemble import assemble
from spa_mj.engines import analytic as A
from spa_mj.engines import simulate
from spa_mj.scenario import ScenarioError, load_scenario
from spa_mj.model.sensors import Sensor

RUN1 = str(Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml")
LQR = 'controller={kind="lqr"}'


def scenario(*overrides, t_final=0.3):
    return load_scenario(RUN1, [f"sim.t_final={t_final}", f"sim.t_steady={t_final / 2}", *overrides])


def mujoco(*overrides, callbacks="native", **kw):
    return scenario('sim.engine="mujoco"', "sim.integrator=Euler", "sim.timestep=1e-5",
                    f'sim.callbacks="{callbacks}"', *overrides, **kw)


# ------------------------------------------------------------ the model


def test_encoder_is_a_floor_to_whole_counts():
    s = Sensor(counts=(1024, 4096))
    q = 2 * math.pi / 1024
    for theta in (-3.7, -q, -1e-12, 0.0, 1e-12, q, 0.5, 7.123456):
        m = s.quantise(theta, 0)
        assert m <= theta < m + q * (1 + 1e-12)
        assert abs(m / q - round(m / q)) < 1e-9  # a whole number of counts
    assert s.quantise(q * 3.5, 0) == pytest.approx(3 * q, rel=1e-15)
    assert s.quantise(-q * 0.5, 0) == pytest.approx(-q, rel=1e-15)
    x = np.array([0.3, 1.5, 1.2, -4.0])
    m = s.measure(0.0, x)
    assert m[1] == 1.5 and m[3] == -4.0  # velocities exact
    assert 0 <= x[2] - m[2] < 2 * math.pi / 4096
    ideal = Sensor()
    assert ideal.ideal and ideal.measure(0.0, x) is x


def test_noise_is_held_over_each_interval_and_seeded():
    s = Sensor(std=(1e-3, 0.0, 2e-3, 0.5), seed=3, period=1e-3, t_final=20.0)
    x = np.zeros(4)
    a, b = s.measure(0.0042, x), s.measure(0.0047, x)
    assert np.array_equal(a, b)  # the same interval [4 ms, 5 ms)
    assert not np.array_equal(a, s.measure(0.005, x))  # the next one starts at 5 ms
    assert a[1] == 0.0  # no noise asked on θ2'
    assert np.array_equal(a, Sensor(std=(1e-3, 0.0, 2e-3, 0.5), seed=3, period=1e-3, t_final=20.0).measure(0.0042, x))
    assert not np.array_equal(a, Sensor(std=(1e-3, 0.0, 2e-3, 0.5), seed=4, period=1e-3, t_final=20.0).measure(0.0042, x))
    std = s.table.std(axis=0)  # 20002 samples: the standard deviation within 3 %
    assert std[0] == pytest.approx(1e-3, rel=0.03) and std[2] == pytest.approx(2e-3, rel=0.03)
    assert std[3] == pytest.approx(0.5, rel=0.03) and std[1] == 0.0
    # a sample instant computed with round-off falls into its own interval
    assert s.index(3 * 0.001) == 3 and s.index(0.0029999999999999996) == 3


@pytest.mark.parametrize("overrides, word", [
    (["sensor.delay=1"], "needs sim.control_mode = 'sampled'"),
    (["sensor.velocity=difference"], "needs sim.control_mode = 'sampled'"),
    (["sim.control_mode=sampled", "sim.engine=mujoco", "sensor.velocity=difference",
      "sensor.noise_std=[0, 1, 0, 0]"], "velocity entries must be 0"),
    (["sensor.encoder_counts=-1"], "sensor.encoder_counts must be"),
    (["sensor.encoder_counts=[1, 2, 3]"], "sensor.encoder_counts must have 2 entries"),
    (["sensor.noise_std=-1"], "sensor.noise_std must be >= 0"),
    (["sensor.delay=0.5"], "sensor.delay must be an integer"),
    (["sensor.seed=true"], "sensor.seed must be an integer"),
    (["sensor.noise_std=1e-3", "sim.engine=mujoco", "sim.control_mode=sampled", "sim.timestep=1e-6",
      "sim.control_period=1e-6"], "sensor noise samples .*noise_samples"),
])
def test_bad_sensor_keys_are_one_line(overrides, word):
    with pytest.raises(ScenarioError, match=word) as info:
        load_scenario(None, overrides)
    assert "\n" not in str(info.value)


# ---------------------------------------------------- continuous mode, engines


def test_encoders_in_the_native_kernel_are_bit_identical_to_python():
    """1024 counts on both shafts, SPA: the compiled quantisation is the Python one, bit for bit;
    the record's x_measured is the sensor's reading of its true x."""
    over = ["sensor.encoder_counts=1024"]
    rn = simulate(assemble(mujoco(*over)))
    rp = simulate(assemble(mujoco(*over, callbacks="python")))
    assert rn.extra["callbacks"] == "native" and "callbacks_fallback" not in rn.extra
    assert np.array_equal(rn.x, rp.x) and np.array_equal(rn.z, rp.z)
    ideal = simulate(assemble(mujoco()))
    assert np.max(np.abs(ideal.x[:, 0] - rn.x[:, 0])) > 1e-6  # the encoders act
    q = 2 * math.pi / 1024
    xm = rn.x_measured
    assert np.array_equal(xm[:, [1, 3]], rn.x[:, [1, 3]])
    for j in (0, 2):
        assert np.all(xm[:, j] <= rn.x[:, j]) and np.all(rn.x[:, j] - xm[:, j] < q)
        assert np.allclose(xm[:, j] / q, np.round(xm[:, j] / q), atol=1e-9)


def test_noise_in_continuous_mode_falls_back_to_python_with_the_reason():
    over = ["sensor.noise_std=1e-3", "sensor.seed=5"]
    r = simulate(assemble(mujoco(*over, t_final=0.05)))
    assert r.extra["callbacks"] == "python" and "sensor.noise_std" in r.extra["callbacks_fallback"]
    sensor = Sensor(std=(1e-3, 0.0, 1e-3, 0.0), seed=5, period=1e-3, t_final=0.05)
    expect = np.array([sensor.measure(t, x) for t, x in zip(r.t, r.x)])
    assert np.array_equal(r.x_measured, expect)
    assert np.array_equal(r.x_measured[:, 1], r.x[:, 1])


def test_engines_agree_with_noise_held_per_record_interval():
    """LQR with held angle noise: the analytic engine integrates one noise interval at a time, MuJoCo
    (RK4, 1e-5 s) steps through them; the load angle agrees to the RK4 parity bound (1e-5 rad),
    while the noise moves it by far more."""
    over = [LQR, "sensor.noise_std=1e-3", "sensor.seed=1"]
    ra = A.simulate(assemble(scenario(*over, t_final=0.2)))
    sc = scenario(*over, 'sim.engine="mujoco"', "sim.integrator=RK4", "sim.timestep=1e-5", t_final=0.2)
    rm = simulate(assemble(sc))
    clean = A.simulate(assemble(scenario(LQR, t_final=0.2)))
    err = np.max(np.abs(ra.x[:, 0] - rm.x[:, 0]))
    assert err < 1e-5 and np.max(np.abs(clean.x[:, 0] - ra.x[:, 0])) > 10 * err


# ---------------------------------------------------------------- sampled mode


def sampled(*overrides, callbacks="native"):
    return mujoco("sim.control_mode=sampled", "sim.control_period=1e-3", *overrides, callbacks=callbacks)


def test_delay_and_differences_as_defined_and_bit_identical():
    """Sampled at T = 1 ms = record_dt: the controller at sample k saw the reading of sample k - 2
    (encoder 4096, held noise, velocities differenced); recomputed from the true states on the tape."""
    over = [LQR, "sensor.encoder_counts=4096", "sensor.noise_std=[1e-4, 0, 2e-4, 0]", "sensor.seed=9",
            "sensor.delay=2", "sensor.velocity=difference"]
    rn = simulate(assemble(sampled(*over)))
    rp = simulate(assemble(sampled(*over, callbacks="python")))
    assert rn.extra["callbacks"] == "native" and not rn.diverged
    assert np.array_equal(rn.x, rp.x) and np.array_equal(rn.u_cmd, rp.u_cmd)
    sensor = Sensor(counts=(4096, 4096), std=(1e-4, 0, 2e-4, 0), seed=9, period=1e-3, t_final=0.3)
    T = 1e-3
    fresh = np.array([sensor.measure(k * T, x, k) for k, x in enumerate(rn.x)])  # grid = samples
    vel = fresh.copy()
    vel[0, [1, 3]] = rn.x[0, [1, 3]]
    vel[1:, 1] = np.diff(fresh[:, 0]) / T
    vel[1:, 3] = np.diff(fresh[:, 2]) / T
    seen = np.vstack([vel[:1], vel[:1], vel[:-2]])  # delay 2: k - 2, the first reading before that
    assert np.array_equal(rn.x_measured, seen)
    # the held torque is the controller's law at what it saw
    ctrl = assemble(sampled(*over)).controller
    k = 57
    assert rn.u_cmd[k] == pytest.approx(ctrl.u(rn.t[k], seen[k], rn.z[k]), rel=1e-12)


def test_sampled_noise_is_drawn_once_per_control_period():
    """record_dt = 1 ms, control_period = 2 ms: the reading changes only at the sample instants."""
    over = [LQR, "sensor.noise_std=1e-3", "sim.control_period=2e-3"]
    r = simulate(assemble(sampled(*over)))
    xm = r.x_measured
    assert np.array_equal(xm[1::2], xm[0:-1:2])  # held between samples
    assert not np.array_equal(xm[2::2], xm[0:-2:2])


def test_ideal_sensor_changes_nothing():
    base = simulate(assemble(sampled(LQR)))
    assert base.x_measured is None and np.array_equal(base.measured, base.x)
    exact = simulate(assemble(sampled(LQR, "sensor.encoder_counts=0", "sensor.noise_std=0")))
    assert np.array_equal(exact.x, base.x)
    assert dataclasses.asdict(assemble(sampled(LQR)).scenario.sensor)["velocity"] == "exact"


def test_cli_refuses_a_continuous_delay_with_one_line_exit_2(tmp_path, capsys):
    from spa_mj import cli

    rc = cli.main(["simulate", "--set", "sensor.delay=3", "--out", str(tmp_path / "r"), "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "sensor.delay = 3 needs sim.control_mode = 'sampled'" in err[0]
    assert not (tmp_path / "r").exists()
