<!--
  RAVEN II surgical robot, gold (left) arm, cable actuated.

  Sources (see models/README.md for every number): King et al. UWEETR-2012-0006 kinematics,
  uw-biorobotics/raven2 control constants, Alemzadeh et al. dynamic model ("tuned" values),
  AMBF RAVEN masses. Summarised in shared/raven2-facts.md.

  Conventions
  - The world frame is DH frame 0, at the remote centre of motion (RCM). x0 points up, so
    gravity is along -x0. Every positioning axis passes through the origin.
  - Each link body is the modified-DH frame i at joint value 0; its joint turns (slides) about
    its local z. A body's euler="alpha 0 theta_offset" is Rx(alpha(i-1)) Rz(theta offset).
  - Link joints are in rad (insertion in m). Rotor joints are motor-shaft angles in rad, before
    the gearbox, i.e. what the 4000-cpr motor encoders read.
  - Motor-side constants in the sources are stated at the gearbox output (capstan); they are
    converted here to the motor shaft: inertia / N^2, viscous / N^2, Coulomb / N.
  - Cables are fixed tendons: length = (r/N) * rotor - (coupled joint take-up), zero when the
    cable is unstretched. Their stiffness is the linearised Alemzadeh spring: tension
    ke*(e^D - e^-D) = 2 ke D (the cubic term is below 1e-7 relative for D < 1 mm); damping 2 be.
    springlength is a dead band (backlash): no spring force while the stretch is inside it.
  - Actuators take capstan torque in Nm (gear = 1/N on the shaft). The RAVEN controller runs in
    Python (twin.control) or, for batched replay, as in-engine servo actuators (twin.model).
  - The home pose and the rotor angles that match it are set by twin.model from the facts.
  - Collisions are off: the arm touches nothing.
  Needs MuJoCo >= 3.2 (tendon dead band); built and tested with 4.0.1.
-->
<mujoco model="raven2_gold">
  <compiler angle="degree" eulerseq="xyz" autolimits="true"/>

  <!-- 1 ms = one RAVEN control tick; implicitfast integrates the stiff cable damping. -->
  <option timestep="0.001" integrator="implicitfast" gravity="-9.81 0 0">
    <flag contact="disable"/>
  </option>

  <default>
    <default class="raven">
      <geom contype="0" conaffinity="0" group="1" rgba="0.75 0.62 0.25 1"/>
      <site group="4" size="0.002"/>
      <default class="link_hinge">
        <joint type="hinge" axis="0 0 1" limited="true"/>
      </default>
      <default class="rotor">
        <!-- Rotor: motor-shaft angle; inertia as armature (2.847e-4 kg m^2 at the capstan / 12.25^2). -->
        <joint type="hinge" axis="0 0 1" limited="false" armature="1.8972e-6"/>
        <geom type="cylinder" size="0.012 0.02" mass="0.001" rgba="0.2 0.2 0.25 1"/>
      </default>
      <default class="tool_rotor">
        <!-- RE30 rotor, 34.5 g cm^2 (datasheet), not in the facts: a starting value. The damping
             (drive and pulley losses, chosen) gives the rotor-cable mode a damping ratio near 0.5;
             the RAVEN tool servos have no D term, and without it the tool rang for seconds. -->
        <joint type="hinge" axis="0 0 1" limited="false" armature="3.45e-6" damping="3e-4"/>
        <geom type="cylinder" size="0.008 0.015" mass="0.001" rgba="0.2 0.2 0.25 1"/>
      </default>
      <default class="big_cable">
        <!-- +-0.5 um of cable dead band (backlash), a tuned starting value. -->
        <tendon springlength="-5e-7 5e-7"/>
      </default>
      <default class="tool_cable">
        <!-- Tool cables: not in the facts; 5000 N/m and 20 N s/m are starting values. -->
        <tendon stiffness="5000" damping="20" springlength="-5e-7 5e-7"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light pos="0.3 0 0.5" dir="-1 0 -1"/>
    <site name="rcm" class="raven" size="0.004" rgba="1 0 0 1" group="2"/>

    <!-- Link 1: shoulder. DH row 1: alpha0 = 0, theta1 = J1 + 205 deg. -->
    <body name="shoulder_link" childclass="raven" euler="0 0 205">
      <joint name="shoulder" class="link_hinge" range="0 90" damping="0.00505" frictionloss="0.505"/>
      <!-- mass 0.503 kg (Alemzadeh), COM from the controller's gravity model (frame 1).
           diaginertia set so that M11 at home is 0.216 kg m^2 (facts section 4). -->
      <inertial pos="0.0065 0.09775 -0.13771" mass="0.503" diaginertia="0.0501 0.0501 0.0501"/>
      <geom type="capsule" fromto="0 0 0 0.013 0.1955 -0.2754" size="0.012"/>

      <!-- Link 2: elbow. DH row 2: alpha1 = 75 deg, theta2 = J2 + 180 deg. -->
      <body name="elbow_link" euler="75 0 180">
        <joint name="elbow" class="link_hinge" range="45 135" damping="0.00245" frictionloss="0.49"/>
        <!-- mass 0.753 kg, COM from the controller's gravity model (frame 2); M22 at home 0.100. -->
        <inertial pos="-0.002 -0.18274 -0.23053" mass="0.753" diaginertia="0.0334 0.0334 0.0334"/>
        <geom type="capsule" fromto="0 0 0 -0.004 -0.3655 -0.4611" size="0.012"/>

        <!-- Link 3: tool carriage and shaft. DH row 3: alpha2 = 128 deg, theta3 = 90 deg fixed,
             d3 = J3 (m): the carriage slides along z3, the RCM stays at the world origin. -->
        <body name="insertion_link" euler="128 0 90">
          <joint name="insertion" type="slide" axis="0 0 1" range="0.23 0.56" damping="0.0053" frictionloss="0.53"/>
          <!-- mass 0.407 kg at the frame-3 origin (carriage). -->
          <inertial pos="0 0 0" mass="0.407" diaginertia="1e-4 1e-4 1e-4"/>
          <geom type="box" size="0.02 0.015 0.03" rgba="0.3 0.3 0.35 1"/>

          <!-- Tool shaft: d4 = -0.47 m, theta4 = roll. Shaft mass 0.03 kg (AMBF). -->
          <body name="tool_shaft" pos="0 0 -0.47">
            <joint name="roll" class="link_hinge" range="-182 182" armature="2e-5" damping="4e-3"/>
            <inertial pos="0 0 0.235" mass="0.03" diaginertia="5.5e-4 5.5e-4 1e-7"/>
            <geom type="cylinder" fromto="0 0 0 0 0 0.47" size="0.0042" rgba="0.7 0.7 0.75 1"/>

            <!-- Wrist: alpha4 = 90 deg, theta5 = J5 - 90 deg. 5 g (AMBF). -->
            <body name="wrist_link" euler="90 0 -90">
              <joint name="wrist" class="link_hinge" range="-70 70" armature="2e-5" damping="4e-3"/>
              <inertial pos="0.0065 0 0" mass="0.005" diaginertia="1e-7 1e-7 1e-7"/>
              <geom type="capsule" fromto="0 0 0 0.013 0 0" size="0.003"/>
              <site name="wrist_point"/>

              <!-- Grasper: alpha5 = 90 deg, a5 = Lw = 0.013 m; the jaws turn about z6. -->
              <body name="grasper" pos="0.013 0 0" euler="90 0 0">
                <site name="tip" size="0.003" rgba="0 1 0 1" group="2"/>
                <!-- Payload: mass set per load condition by twin.model (0 or 0.5 kg). -->
                <body name="payload">
                  <inertial pos="0 0 0" mass="1e-9" diaginertia="1e-12 1e-12 1e-12"/>
                  <geom name="payload" type="sphere" size="0.006" mass="0" rgba="0.2 0.4 0.9 0.6"/>
                </body>
                <body name="jaw_1_link">
                  <joint name="jaw_1" class="link_hinge" range="-105 105" armature="2e-5" damping="4e-3"/>
                  <inertial pos="0.005 0 0" mass="0.005" diaginertia="1e-7 1e-7 1e-7"/>
                  <geom type="box" pos="0.005 0 0.001" size="0.005 0.0015 0.0008"/>
                </body>
                <body name="jaw_2_link">
                  <joint name="jaw_2" class="link_hinge" range="-105 105" armature="2e-5" damping="4e-3"/>
                  <inertial pos="0.005 0 0" mass="0.005" diaginertia="1e-7 1e-7 1e-7"/>
                  <geom type="box" pos="0.005 0 -0.001" size="0.005 0.0015 0.0008"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- Motor pack on the base. Each rotor is a motor-shaft angle; only the cables connect it
         to the links. Shaft friction: Coulomb 0.0406 / 0.0719 / 0.0511 Nm and viscous
         2.47e-3 / 2.43e-3 / 2.84e-3 Nm s/rad at the capstan (Alemzadeh), converted. -->
    <body name="motor_pack" pos="0.25 0.15 0.05">
      <geom type="box" size="0.03 0.06 0.04" class="raven" rgba="0.25 0.25 0.3 0.3"/>
      <body name="shoulder_rotor_body" pos="0 -0.045 0.06" childclass="raven">
        <joint name="shoulder_rotor" class="rotor" damping="1.6460e-5" frictionloss="3.3143e-3"/>
        <geom class="rotor"/>
      </body>
      <body name="elbow_rotor_body" pos="0 -0.015 0.06" childclass="raven">
        <joint name="elbow_rotor" class="rotor" damping="1.6193e-5" frictionloss="5.8694e-3"/>
        <geom class="rotor"/>
      </body>
      <body name="insertion_rotor_body" pos="0 0.015 0.06" childclass="raven">
        <joint name="insertion_rotor" class="rotor" damping="1.8925e-5" frictionloss="4.1714e-3"/>
        <geom class="rotor"/>
      </body>
      <body name="roll_rotor_body" pos="0 0.045 0.06" childclass="raven">
        <joint name="roll_rotor" class="tool_rotor"/>
        <geom class="tool_rotor"/>
      </body>
      <body name="wrist_rotor_body" pos="0 -0.03 -0.06" childclass="raven">
        <joint name="wrist_rotor" class="tool_rotor"/>
        <geom class="tool_rotor"/>
      </body>
      <body name="jaw_1_rotor_body" pos="0 0 -0.06" childclass="raven">
        <joint name="jaw_1_rotor" class="tool_rotor"/>
        <geom class="tool_rotor"/>
      </body>
      <body name="jaw_2_rotor_body" pos="0 0.03 -0.06" childclass="raven">
        <joint name="jaw_2_rotor" class="tool_rotor"/>
        <geom class="tool_rotor"/>
      </body>
    </body>
  </worldbody>

  <!-- Cables. Coefficients (m per rad, or per m) = r/N on the rotor and -(r/N) * C[k, j] on
       each joint j the cable takes up, C the coupling of twin/transmission.py (checked by
       tests/test_model.py). r/N = 5.675 mm / 12.25 for J1-J3, 5.005 mm / (26/7) for the tool. -->
  <tendon>
    <!-- Shoulder: ke 720000 N, be 4000 -> 1.44e6 N/m, 8000 N s/m. -->
    <fixed name="shoulder_cable" class="big_cable" stiffness="1.44e6" damping="8000">
      <joint joint="shoulder_rotor" coef="0.0004632653061"/>
      <joint joint="shoulder" coef="-0.06309673469"/>
    </fixed>
    <!-- Elbow: wraps the shoulder (0.14545). ke 176000, be 1380. -->
    <fixed name="elbow_cable" class="big_cable" stiffness="3.52e5" damping="2760">
      <joint joint="elbow_rotor" coef="0.0004632653061"/>
      <joint joint="elbow" coef="-0.056296"/>
      <joint joint="shoulder" coef="-0.0081882532"/>
    </fixed>
    <!-- Insertion: couples to shoulder and elbow. ke 9250, be 400. -->
    <fixed name="insertion_cable" class="big_cable" stiffness="18500" damping="800">
      <joint joint="insertion_rotor" coef="0.0004632653061"/>
      <joint joint="insertion" coef="-1.00000449"/>
      <joint joint="shoulder" coef="-0.007797435009"/>
      <joint joint="elbow" coef="-0.008077436266"/>
    </fixed>
    <!-- Tool cables pay out with the carriage one for one (m_ins / 2.9087). -->
    <fixed name="roll_cable" class="tool_cable">
      <joint joint="roll_rotor" coef="0.0013475"/>
      <joint joint="roll" coef="-0.0072697625"/>
      <joint joint="insertion" coef="-1.000004641"/>
      <joint joint="shoulder" coef="-0.00779743619"/>
      <joint joint="elbow" coef="-0.008077437489"/>
    </fixed>
    <fixed name="wrist_cable" class="tool_cable">
      <joint joint="wrist_rotor" coef="0.0013475"/>
      <joint joint="wrist" coef="-0.01211672"/>
      <joint joint="insertion" coef="-1.000004641"/>
      <joint joint="shoulder" coef="-0.00779743619"/>
      <joint joint="elbow" coef="-0.008077437489"/>
    </fixed>
    <fixed name="jaw_1_cable" class="tool_cable">
      <joint joint="jaw_1_rotor" coef="0.0013475"/>
      <joint joint="jaw_1" coef="-0.01211672"/>
      <joint joint="insertion" coef="-1.000004641"/>
      <joint joint="shoulder" coef="-0.00779743619"/>
      <joint joint="elbow" coef="-0.008077437489"/>
    </fixed>
    <fixed name="jaw_2_cable" class="tool_cable">
      <joint joint="jaw_2_rotor" coef="0.0013475"/>
      <joint joint="jaw_2" coef="-0.01211672"/>
      <joint joint="insertion" coef="-1.000004641"/>
      <joint joint="shoulder" coef="-0.00779743619"/>
      <joint joint="elbow" coef="-0.008077437489"/>
    </fixed>
  </tendon>

  <!-- Actuators, all on the rotor shafts with gear 1/N so ctrl and force are capstan Nm.
       *_motor: the torque the Python control path writes (DAC output).
       twin.model adds *_servo actuators (the in-engine RAVEN PD, from the gains in use) for
       batched replay; the *_motor ones then carry gravity feed-forward and torque injection. -->
  <actuator>
    <motor name="shoulder_motor" joint="shoulder_rotor" gear="0.08163265306"/>
    <motor name="elbow_motor" joint="elbow_rotor" gear="0.08163265306"/>
    <motor name="insertion_motor" joint="insertion_rotor" gear="0.08163265306"/>
    <motor name="roll_motor" joint="roll_rotor" gear="0.2692307692"/>
    <motor name="wrist_motor" joint="wrist_rotor" gear="0.2692307692"/>
    <motor name="jaw_1_motor" joint="jaw_1_rotor" gear="0.2692307692"/>
    <motor name="jaw_2_motor" joint="jaw_2_rotor" gear="0.2692307692"/>
  </actuator>

  <sensor>
    <!-- Motor encoders (true shaft angle; quantised to 4000 cpr by twin.telemetry). -->
    <jointpos name="shoulder_rotor_pos" joint="shoulder_rotor"/>
    <jointpos name="elbow_rotor_pos" joint="elbow_rotor"/>
    <jointpos name="insertion_rotor_pos" joint="insertion_rotor"/>
    <jointpos name="roll_rotor_pos" joint="roll_rotor"/>
    <jointpos name="wrist_rotor_pos" joint="wrist_rotor"/>
    <jointpos name="jaw_1_rotor_pos" joint="jaw_1_rotor"/>
    <jointpos name="jaw_2_rotor_pos" joint="jaw_2_rotor"/>
    <!-- Link positions (the external encoders read J1-J3 of these). -->
    <jointpos name="shoulder_pos" joint="shoulder"/>
    <jointpos name="elbow_pos" joint="elbow"/>
    <jointpos name="insertion_pos" joint="insertion"/>
    <jointpos name="roll_pos" joint="roll"/>
    <jointpos name="wrist_pos" joint="wrist"/>
    <jointpos name="jaw_1_pos" joint="jaw_1"/>
    <jointpos name="jaw_2_pos" joint="jaw_2"/>
    <framepos name="tip_pos" objtype="site" objname="tip"/>
    <tendonpos name="shoulder_cable_stretch" tendon="shoulder_cable"/>
  </sensor>

</mujoco>
