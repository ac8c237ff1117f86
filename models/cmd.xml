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

  The picture (docs/render.md): the drive disk with the sun gear, a planetary gear
  stage (ratio gr: the carrier turns at theta1/gr), the claw coupling of the
  backlash, the torsion bar (the spring) and the load disk; the camera `side` and
  the lights. Everything that moves besides the two disks is a mocap body (no
  joint, no mass, posed by spa_mj.render from the recorded state only): the
  dynamics is that of the two hinged bodies alone, bit for bit
  (tests/test_render.py runs the model with its visuals stripped).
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
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.93 0.95 0.98" rgb2="0.75 0.8 0.88" width="256" height="256"/>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.9 0.9 0.9" rgb2="0.8 0.8 0.8" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="6 6"/>
    <material name="drive" rgba="0.85 0.35 0.2 1"/>
    <material name="load" rgba="0.2 0.45 0.85 0.55"/>
    <material name="gear" rgba="0.85 0.65 0.2 1" specular="0.5"/>
    <material name="carrier" rgba="0.3 0.65 0.35 1"/>
    <material name="coupling" rgba="0.55 0.55 0.6 1"/>
    <material name="mark" rgba="0.97 0.97 0.97 1"/>
    <material name="frame" rgba="0.35 0.35 0.38 1"/>
  </asset>

  <default>
    <!-- every geom is visual only: no mass, no contacts (contacts are disabled anyway) -->
    <geom contype="0" conaffinity="0" mass="0" density="0" group="1"/>
  </default>

  <worldbody>
    <light name="key" pos="0.6 -0.8 1.2" dir="-0.45 0.6 -0.9" directional="true" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <light name="fill" pos="-0.8 -0.4 0.6" dir="0.8 0.4 -0.4" directional="true" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <camera name="side" pos="0.368 -0.448 0.552" xyaxes="0.7727 0.6347 0 -0.3793 0.4617 0.8019" fovy="40"/>
    <geom name="floor" type="plane" pos="0 0 -0.11" size="0.5 0.5 0.01" material="floor"/>

    <!-- motor housing (static) -->
    <geom name="housing" type="box" pos="0 0 -0.07" size="0.045 0.045 0.04" material="frame"/>

    <!-- drive: the motor disk, its shaft and the sun gear of the gear stage, angle theta1 -->
    <body name="drive" pos="0 0 0">
      <joint name="drive" type="hinge" axis="0 0 1" damping="0.004"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.000425 0.000425 0.000425"/>
      <geom name="drive_disk" type="cylinder" size="0.035 0.01" material="drive"/>
      <geom name="drive_mark" type="box" pos="0.038 0 0" size="0.012 0.004 0.006" material="mark"/>
      <geom name="drive_shaft" type="cylinder" pos="0 0 0.042" size="0.005 0.032" material="drive"/>
      <geom name="sun" type="cylinder" pos="0 0 0.08" size="0.0175 0.006" material="gear"/>
      <geom name="sun_tooth0" type="box" pos="0.0195 0 0.08" quat="1 0 0 0" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="sun_tooth1" type="box" pos="0.01578 0.01146 0.08" quat="0.9511 0 0 0.309" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="sun_tooth2" type="box" pos="0.006026 0.01855 0.08" quat="0.809 0 0 0.5878" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="sun_tooth3" type="box" pos="-0.006026 0.01855 0.08" quat="0.5878 0 0 0.809" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="sun_tooth4" type="box" pos="-0.01578 0.01146 0.08" quat="0.309 0 0 0.9511" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="sun_tooth5" type="box" pos="-0.0195 0 0.08" quat="0 0 0 1" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="sun_tooth6" type="box" pos="-0.01578 -0.01146 0.08" quat="-0.309 0 0 0.9511" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="sun_tooth7" type="box" pos="-0.006026 -0.01855 0.08" quat="-0.5878 0 0 0.809" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="sun_tooth8" type="box" pos="0.006026 -0.01855 0.08" quat="-0.809 0 0 0.5878" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="sun_tooth9" type="box" pos="0.01578 -0.01146 0.08" quat="-0.9511 0 0 0.309" size="0.0025 0.0022 0.006" material="gear"/>
    </body>

    <!-- the gear stage (ratio gr): a planetary gear, sun on the drive, ring fixed, the
         carrier its output at theta1/gr. The ring is static; the planets, the carrier and
         everything above it are mocap bodies (no joints, no mass), posed by spa_mj.render
         from the recorded state, so the physics is that of the two bodies alone. -->
    <geom name="ring_tooth0" type="box" pos="0.0605 0 0.08" quat="1 0 0 0" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth1" type="box" pos="0.05918 0.01258 0.08" quat="0.9945 0 0 0.1045" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth2" type="box" pos="0.05527 0.02461 0.08" quat="0.9781 0 0 0.2079" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth3" type="box" pos="0.04895 0.03556 0.08" quat="0.9511 0 0 0.309" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth4" type="box" pos="0.04048 0.04496 0.08" quat="0.9135 0 0 0.4067" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth5" type="box" pos="0.03025 0.05239 0.08" quat="0.866 0 0 0.5" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth6" type="box" pos="0.0187 0.05754 0.08" quat="0.809 0 0 0.5878" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth7" type="box" pos="0.006324 0.06017 0.08" quat="0.7431 0 0 0.6691" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth8" type="box" pos="-0.006324 0.06017 0.08" quat="0.6691 0 0 0.7431" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth9" type="box" pos="-0.0187 0.05754 0.08" quat="0.5878 0 0 0.809" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth10" type="box" pos="-0.03025 0.05239 0.08" quat="0.5 0 0 0.866" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth11" type="box" pos="-0.04048 0.04496 0.08" quat="0.4067 0 0 0.9135" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth12" type="box" pos="-0.04895 0.03556 0.08" quat="0.309 0 0 0.9511" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth13" type="box" pos="-0.05527 0.02461 0.08" quat="0.2079 0 0 0.9781" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth14" type="box" pos="-0.05918 0.01258 0.08" quat="0.1045 0 0 0.9945" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth15" type="box" pos="-0.0605 0 0.08" quat="0 0 0 1" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth16" type="box" pos="-0.05918 -0.01258 0.08" quat="-0.1045 0 0 0.9945" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth17" type="box" pos="-0.05527 -0.02461 0.08" quat="-0.2079 0 0 0.9781" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth18" type="box" pos="-0.04895 -0.03556 0.08" quat="-0.309 0 0 0.9511" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth19" type="box" pos="-0.04048 -0.04496 0.08" quat="-0.4067 0 0 0.9135" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth20" type="box" pos="-0.03025 -0.05239 0.08" quat="-0.5 0 0 0.866" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth21" type="box" pos="-0.0187 -0.05754 0.08" quat="-0.5878 0 0 0.809" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth22" type="box" pos="-0.006324 -0.06017 0.08" quat="-0.6691 0 0 0.7431" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth23" type="box" pos="0.006324 -0.06017 0.08" quat="-0.7431 0 0 0.6691" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth24" type="box" pos="0.0187 -0.05754 0.08" quat="-0.809 0 0 0.5878" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth25" type="box" pos="0.03025 -0.05239 0.08" quat="-0.866 0 0 0.5" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth26" type="box" pos="0.04048 -0.04496 0.08" quat="-0.9135 0 0 0.4067" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth27" type="box" pos="0.04895 -0.03556 0.08" quat="-0.9511 0 0 0.309" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth28" type="box" pos="0.05527 -0.02461 0.08" quat="-0.9781 0 0 0.2079" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_tooth29" type="box" pos="0.05918 -0.01258 0.08" quat="-0.9945 0 0 0.1045" size="0.0025 0.0022 0.006" material="frame"/>
    <geom name="ring_rim0" type="box" pos="0.066 0 0.08" quat="1 0 0 0" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim1" type="box" pos="0.06456 0.01372 0.08" quat="0.9945 0 0 0.1045" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim2" type="box" pos="0.06029 0.02684 0.08" quat="0.9781 0 0 0.2079" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim3" type="box" pos="0.0534 0.03879 0.08" quat="0.9511 0 0 0.309" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim4" type="box" pos="0.04416 0.04905 0.08" quat="0.9135 0 0 0.4067" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim5" type="box" pos="0.033 0.05716 0.08" quat="0.866 0 0 0.5" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim6" type="box" pos="0.0204 0.06277 0.08" quat="0.809 0 0 0.5878" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim7" type="box" pos="0.006899 0.06564 0.08" quat="0.7431 0 0 0.6691" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim8" type="box" pos="-0.006899 0.06564 0.08" quat="0.6691 0 0 0.7431" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim9" type="box" pos="-0.0204 0.06277 0.08" quat="0.5878 0 0 0.809" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim10" type="box" pos="-0.033 0.05716 0.08" quat="0.5 0 0 0.866" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim11" type="box" pos="-0.04416 0.04905 0.08" quat="0.4067 0 0 0.9135" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim12" type="box" pos="-0.0534 0.03879 0.08" quat="0.309 0 0 0.9511" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim13" type="box" pos="-0.06029 0.02684 0.08" quat="0.2079 0 0 0.9781" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim14" type="box" pos="-0.06456 0.01372 0.08" quat="0.1045 0 0 0.9945" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim15" type="box" pos="-0.066 0 0.08" quat="0 0 0 1" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim16" type="box" pos="-0.06456 -0.01372 0.08" quat="-0.1045 0 0 0.9945" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim17" type="box" pos="-0.06029 -0.02684 0.08" quat="-0.2079 0 0 0.9781" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim18" type="box" pos="-0.0534 -0.03879 0.08" quat="-0.309 0 0 0.9511" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim19" type="box" pos="-0.04416 -0.04905 0.08" quat="-0.4067 0 0 0.9135" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim20" type="box" pos="-0.033 -0.05716 0.08" quat="-0.5 0 0 0.866" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim21" type="box" pos="-0.0204 -0.06277 0.08" quat="-0.5878 0 0 0.809" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim22" type="box" pos="-0.006899 -0.06564 0.08" quat="-0.6691 0 0 0.7431" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim23" type="box" pos="0.006899 -0.06564 0.08" quat="-0.7431 0 0 0.6691" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim24" type="box" pos="0.0204 -0.06277 0.08" quat="-0.809 0 0 0.5878" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim25" type="box" pos="0.033 -0.05716 0.08" quat="-0.866 0 0 0.5" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim26" type="box" pos="0.04416 -0.04905 0.08" quat="-0.9135 0 0 0.4067" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim27" type="box" pos="0.0534 -0.03879 0.08" quat="-0.9511 0 0 0.309" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim28" type="box" pos="0.06029 -0.02684 0.08" quat="-0.9781 0 0 0.2079" size="0.0035 0.0072 0.008" material="frame"/>
    <geom name="ring_rim29" type="box" pos="0.06456 -0.01372 0.08" quat="-0.9945 0 0 0.1045" size="0.0035 0.0072 0.008" material="frame"/>
    <body name="planet0" mocap="true" pos="0.04 0 0.08">
      <geom name="planet0_wheel" type="cylinder" size="0.0175 0.006" material="gear"/>
      <geom name="planet0_mark" type="box" pos="0.009 0 0.0065" size="0.006 0.0018 0.0008" material="mark"/>
      <geom name="planet0_tooth0" type="box" pos="0.01855 0.006026 0" quat="0.9877 0 0 0.1564" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet0_tooth1" type="box" pos="0.01146 0.01578 0" quat="0.891 0 0 0.454" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet0_tooth2" type="box" pos="0 0.0195 0" quat="0.7071 0 0 0.7071" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet0_tooth3" type="box" pos="-0.01146 0.01578 0" quat="0.454 0 0 0.891" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet0_tooth4" type="box" pos="-0.01855 0.006026 0" quat="0.1564 0 0 0.9877" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet0_tooth5" type="box" pos="-0.01855 -0.006026 0" quat="-0.1564 0 0 0.9877" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet0_tooth6" type="box" pos="-0.01146 -0.01578 0" quat="-0.454 0 0 0.891" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet0_tooth7" type="box" pos="0 -0.0195 0" quat="-0.7071 0 0 0.7071" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet0_tooth8" type="box" pos="0.01146 -0.01578 0" quat="-0.891 0 0 0.454" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet0_tooth9" type="box" pos="0.01855 -0.006026 0" quat="-0.9877 0 0 0.1564" size="0.0025 0.0022 0.006" material="gear"/>
    </body>
    <body name="planet1" mocap="true" pos="-0.02 0.03464 0.08">
      <geom name="planet1_wheel" type="cylinder" size="0.0175 0.006" material="gear"/>
      <geom name="planet1_mark" type="box" pos="0.009 0 0.0065" size="0.006 0.0018 0.0008" material="mark"/>
      <geom name="planet1_tooth0" type="box" pos="0.01855 0.006026 0" quat="0.9877 0 0 0.1564" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet1_tooth1" type="box" pos="0.01146 0.01578 0" quat="0.891 0 0 0.454" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet1_tooth2" type="box" pos="0 0.0195 0" quat="0.7071 0 0 0.7071" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet1_tooth3" type="box" pos="-0.01146 0.01578 0" quat="0.454 0 0 0.891" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet1_tooth4" type="box" pos="-0.01855 0.006026 0" quat="0.1564 0 0 0.9877" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet1_tooth5" type="box" pos="-0.01855 -0.006026 0" quat="-0.1564 0 0 0.9877" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet1_tooth6" type="box" pos="-0.01146 -0.01578 0" quat="-0.454 0 0 0.891" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet1_tooth7" type="box" pos="0 -0.0195 0" quat="-0.7071 0 0 0.7071" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet1_tooth8" type="box" pos="0.01146 -0.01578 0" quat="-0.891 0 0 0.454" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet1_tooth9" type="box" pos="0.01855 -0.006026 0" quat="-0.9877 0 0 0.1564" size="0.0025 0.0022 0.006" material="gear"/>
    </body>
    <body name="planet2" mocap="true" pos="-0.02 -0.03464 0.08">
      <geom name="planet2_wheel" type="cylinder" size="0.0175 0.006" material="gear"/>
      <geom name="planet2_mark" type="box" pos="0.009 0 0.0065" size="0.006 0.0018 0.0008" material="mark"/>
      <geom name="planet2_tooth0" type="box" pos="0.01855 0.006026 0" quat="0.9877 0 0 0.1564" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet2_tooth1" type="box" pos="0.01146 0.01578 0" quat="0.891 0 0 0.454" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet2_tooth2" type="box" pos="0 0.0195 0" quat="0.7071 0 0 0.7071" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet2_tooth3" type="box" pos="-0.01146 0.01578 0" quat="0.454 0 0 0.891" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet2_tooth4" type="box" pos="-0.01855 0.006026 0" quat="0.1564 0 0 0.9877" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet2_tooth5" type="box" pos="-0.01855 -0.006026 0" quat="-0.1564 0 0 0.9877" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet2_tooth6" type="box" pos="-0.01146 -0.01578 0" quat="-0.454 0 0 0.891" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet2_tooth7" type="box" pos="0 -0.0195 0" quat="-0.7071 0 0 0.7071" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet2_tooth8" type="box" pos="0.01146 -0.01578 0" quat="-0.891 0 0 0.454" size="0.0025 0.0022 0.006" material="gear"/>
      <geom name="planet2_tooth9" type="box" pos="0.01855 -0.006026 0" quat="-0.9877 0 0 0.1564" size="0.0025 0.0022 0.006" material="gear"/>
    </body>
    <body name="carrier" mocap="true" pos="0 0 0.0935">
      <geom name="carrier_arm0" type="box" pos="0.02 0 0" quat="1 0 0 0" size="0.024 0.004 0.003" material="carrier"/>
      <geom name="carrier_pin0" type="cylinder" pos="0.04 0 -0.0045" size="0.003 0.003" material="carrier"/>
      <geom name="carrier_arm1" type="box" pos="-0.01 0.01732 0" quat="0.5 0 0 0.866" size="0.024 0.004 0.003" material="carrier"/>
      <geom name="carrier_pin1" type="cylinder" pos="-0.02 0.03464 -0.0045" size="0.003 0.003" material="carrier"/>
      <geom name="carrier_arm2" type="box" pos="-0.01 -0.01732 0" quat="-0.5 0 0 0.866" size="0.024 0.004 0.003" material="carrier"/>
      <geom name="carrier_pin2" type="cylinder" pos="-0.02 -0.03464 -0.0045" size="0.003 0.003" material="carrier"/>
      <geom name="carrier_shaft" type="cylinder" pos="0 0 0.016" size="0.006 0.013" material="carrier"/>
      <geom name="carrier_hub" type="cylinder" pos="0 0 0.0365" size="0.012 0.008" material="carrier"/>
    </body>
    <!-- the claw coupling of the backlash: the dog on the carrier between the two jaws of
         the spring's lower end; the dog's place in the slot shows the gap (magnified) -->
    <body name="dog" mocap="true" pos="0 0 0.13">
      <geom name="dog" type="box" pos="0.026 0 0" size="0.012 0.003 0.008" material="carrier"/>
    </body>
    <body name="spring_end" mocap="true" pos="0 0 0.13">
      <geom name="jaw_plus" type="box" pos="0.01951 0.01719 0" quat="0.9355 0 0 0.3533" size="0.012 0.003 0.008" rgba="0.55 0.55 0.6 1"/>
      <geom name="jaw_minus" type="box" pos="0.01951 -0.01719 0" quat="0.9355 0 0 -0.3533" size="0.012 0.003 0.008" rgba="0.55 0.55 0.6 1"/>
      <geom name="coupling_hub" type="cylinder" pos="0 0 0.011" size="0.014 0.003" material="coupling"/>
    </body>
    <!-- the torsion bar (the spring k) from the coupling to the load: coloured by its
         twist, with fins along it at angles interpolated between its two ends -->
    <geom name="torsion_bar" type="cylinder" pos="0 0 0.2145" size="0.009 0.0705" rgba="0.6 0.6 0.62 1"/>
    <body name="twist0" mocap="true" pos="0 0 0.16">
      <geom name="twist0_fin" type="box" pos="0.013 0 0" size="0.006 0.0022 0.004" material="mark"/>
    </body>
    <body name="twist1" mocap="true" pos="0 0 0.19">
      <geom name="twist1_fin" type="box" pos="0.013 0 0" size="0.006 0.0022 0.004" material="mark"/>
    </body>
    <body name="twist2" mocap="true" pos="0 0 0.22">
      <geom name="twist2_fin" type="box" pos="0.013 0 0" size="0.006 0.0022 0.004" material="mark"/>
    </body>
    <body name="twist3" mocap="true" pos="0 0 0.25">
      <geom name="twist3_fin" type="box" pos="0.013 0 0" size="0.006 0.0022 0.004" material="mark"/>
    </body>
    <body name="twist4" mocap="true" pos="0 0 0.28">
      <geom name="twist4_fin" type="box" pos="0.013 0 0" size="0.006 0.0022 0.004" material="mark"/>
    </body>

    <!-- load: the large disk at the end of the torsion bar, angle theta2 -->
    <body name="load" pos="0 0 0.3">
      <joint name="load" type="hinge" axis="0 0 1" damping="0.05"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.3575 0.3575 0.3575"/>
      <geom name="load_disk" type="cylinder" size="0.15 0.015" material="load"/>
      <geom name="load_mark" type="box" pos="0.12 0 0.017" size="0.03 0.006 0.002" material="mark"/>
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
