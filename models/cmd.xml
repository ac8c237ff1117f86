<!--
  The coupled motor drive (CMD) of docs/equations.md section 1, with the paper's values.

  Two bodies on parallel hinge joints (both about z):
    drive  : angle theta1 (x3), inertia Jd = 0.000425 kg m^2, viscous damping c11 = 0.004
    load   : angle theta2 (x1), inertia Jl = 0.3575   kg m^2, viscous damping c12 = 0.05
  The gear (ratio gr = 4) and the torsional spring on the load side (k = 8.45 N m/rad)
  are one fixed tendon `shaft` whose length is the spring deflection
    L = theta1/gr - theta2 = z                       (docs/equations.md section 1)
  with stiffness k and spring length 0, so it stores k z^2 / 2 and applies
  -k z/gr to the drive and +k z to the load: exactly the two equations of section 1.
  Backlash (a robustness addition, docs/equations.md section 1) is the tendon dead band
  springlength = "-b/2 b/2"; Coulomb friction is joint frictionloss. Both, and every
  parameter, are set by MjSpec edits in spa_mj/engines/mujoco/model.py from the plant;
  timestep and integrator from the sim settings. The values below are the defaults.

  Inertias are explicit (inertiafromgeom="false"): the geoms are visual only and
  carry no mass, so the compiled mass matrix is exactly diag(Jd, Jl).
  Gravity is off and contacts are disabled; autoreset is disabled so that a
  diverging run is reported (spa_mj.engines.mujoco), not silently restarted.

  Actuators:
    `motor`       on the drive. dyntype user: the controller's adaptive state z
                  lives in `act` (actdim = controller.n_z, set by the engine; the
                  SPA controller has one state, phi-hat, docs/equations.md section 6).
                  gainprm 0 and biastype user: the applied torque is the bias alone,
                  u = controller torque, returned by the bias callback.
    `disturbance` the torque d(t) (docs/equations.md section 1) on the drive (or on the
                  load, disturbance.on = "load"), also from the bias callback, so
                  it is evaluated at every integrator stage time.
-->
<mujoco model="cmd">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="2e-5" integrator="RK4" gravity="0 0 0">
    <flag contact="disable" autoreset="disable"/>
  </option>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <material name="drive" rgba="0.85 0.35 0.2 1"/>
    <material name="load" rgba="0.2 0.45 0.85 1"/>
    <material name="shaft" rgba="0.7 0.7 0.7 1"/>
    <material name="mark" rgba="0.95 0.95 0.95 1"/>
    <material name="frame" rgba="0.3 0.3 0.3 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" mass="0"/>
  </default>

  <worldbody>
    <light pos="0 -1 1.5" dir="0 0.6 -1"/>
    <camera name="side" pos="0.55 -0.9 0.45" xyaxes="0.85 0.53 0 -0.2 0.3 0.93"/>
    <!-- motor housing (static) -->
    <geom name="housing" type="box" pos="0 0 -0.07" size="0.045 0.045 0.04" material="frame"/>

    <!-- drive: the small motor disk, angle theta1 -->
    <body name="drive" pos="0 0 0">
      <joint name="drive" type="hinge" axis="0 0 1" damping="0.004"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.000425 0.000425 0.000425"/>
      <geom name="drive_disk" type="cylinder" size="0.035 0.01" material="drive"/>
      <geom name="drive_mark" type="box" pos="0.025 0 0.012" size="0.01 0.004 0.002" material="mark"/>
    </body>

    <!-- load: the large disk at the end of the shaft, angle theta2 -->
    <body name="load" pos="0 0 0.3">
      <joint name="load" type="hinge" axis="0 0 1" damping="0.05"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.3575 0.3575 0.3575"/>
      <geom name="load_disk" type="cylinder" size="0.15 0.015" material="load"/>
      <geom name="load_mark" type="box" pos="0.12 0 0.017" size="0.03 0.006 0.002" material="mark"/>
      <!-- the torsional shaft, drawn on the load side where the spring sits -->
      <geom name="shaft" type="cylinder" pos="0 0 -0.15" size="0.006 0.14" material="shaft"/>
    </body>
  </worldbody>

  <tendon>
    <!-- gear + spring: L = theta1/gr - theta2 (gr = 4), stiffness k, spring length 0 -->
    <fixed name="shaft" stiffness="8.45" springlength="0">
      <joint joint="drive" coef="0.25"/>
      <joint joint="load" coef="-1"/>
    </fixed>
  </tendon>

  <actuator>
    <general name="motor" joint="drive" gear="1" dyntype="user" actdim="1"
             gaintype="fixed" gainprm="0" biastype="user"/>
    <general name="disturbance" joint="drive" gear="1" dyntype="none"
             gaintype="fixed" gainprm="0" biastype="user"/>
  </actuator>
</mujoco>
