<?xml version="1.0"?>
<!--
  KC-135R Stratotanker, JSBSim model written for this project (machine-vision flight control
  SITL, thesis 2.2.1: the tanker flies straight and level at Mach 0.65, 6000 m). Structure
  after JSBSim's own B747 model (metrics, mass balance, four direct-thrust turbofans (no gear: see below),
  FCS channels, six aerodynamic axes); the thesis itself re-scaled a Boeing 747 model.
  Frames: JSBSim structural frame (x aft from the nose, y right, z up), metres.

  SOURCES
    [1] USAF fact sheet KC-135 Stratotanker: span 130 ft 10 in (39.88 m), length 136 ft 3 in
        (41.53 m), height 41 ft 8 in (12.7 m), four CFM International F108-CF-100 turbofans
        of 21,634 lbf, maximum take-off weight 322,500 lb (146,285 kg), fuel 200,000 lb.
    [2] Boeing 717-100/C-135 published data: wing area 2,433 ft^2 (226 m^2), quarter-chord
        sweep 35 deg, dihedral 7 deg; operating empty weight about 124,000 lb (56,245 kg).
    [3] Thesis 2.2.1, 2.12.3 (refuelling condition), this brief: refuelling weight 100-120 t.
  ASSUMPTIONS AND ESTIMATES (stated so; no manufacturer aerodynamic data were used)
    - Refuelling mass 110,000 kg: empty 56,245 kg + 53,755 kg fuel (frozen by sitl.fdm).
    - MAC 6.22 m from the trapezoidal planform (root 8.72 m, taper 0.3).
    - Inertia from the B747's radii of gyration scaled by span (roll) and length (pitch):
      Ixx 3.6e6, Iyy 5.9e6, Izz 9.3e6 kg m^2; Ixz neglected.
    - CG at 25% MAC, at x = 19.0 m; the moment reference is the CG.
    - Linear aerodynamic derivatives at Mach 0.65 (valid roughly Mach 0.5-0.8, small
      angles): CL_alpha 5.0/rad (DATCOM/Helmbold), CL0 0.15, CD = 0.020 + CL^2 / (pi A e)
      with A = 7.04, e = 0.8; Cm_alpha -0.8/rad, Cm_q -20, lateral-directional values of the
      747 class (Cn_beta 0.14, Cl_beta -0.15, Cn_r -0.25, Cl_p -0.35). All are estimates.
    - Surfaces: elevator +-20 deg (+ = trailing edge down, nose down), aileron +-20 deg
      (+ = roll right), rudder +-25 deg (+ = nose left), each behind a first-order actuator
      (time constant 0.1 s, 40 deg/s): hydraulically boosted controls, estimated.
    - Engines: four F108 (../engine/F108.xml) under the wing, thrust line 1.5 m below the CG.
    - Wake hook aero/wake/d* as in the ICE-101 (unused for the tanker, kept for symmetry).
-->
<fdm_config name="KC135" version="2.0" release="ALPHA">
  <fileheader>
    <author>mvfc project</author>
    <filecreationdate>2026-12-12</filecreationdate>
    <description>Boeing KC-135R Stratotanker (estimated aerodynamics)</description>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 226.0 </wingarea>
    <wingspan unit="M"> 39.88 </wingspan>
    <chord unit="M"> 6.22 </chord>
    <htailarea unit="M2"> 46.4 </htailarea>
    <htailarm unit="M"> 17.5 </htailarm>
    <vtailarea unit="M2"> 29.0 </vtailarea>
    <vtailarm unit="M"> 16.5 </vtailarm>
    <location name="AERORP" unit="M"> <x> 19.0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 3.0 </x> <y> -0.5 </y> <z> 1.5 </z> </location>
    <location name="VRP" unit="M"> <x> 19.0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <ixx unit="KG*M2"> 3.6e6 </ixx>
    <iyy unit="KG*M2"> 5.9e6 </iyy>
    <izz unit="KG*M2"> 9.3e6 </izz>
    <ixz unit="KG*M2"> 0 </ixz>
    <emptywt unit="KG"> 56245 </emptywt>
    <location name="CG" unit="M"> <x> 19.0 </x> <y> 0 </y> <z> 0 </z> </location>
  </mass_balance>

  <!-- No landing gear: this SITL flies only airborne, at the refuelling condition, where
       contact forces are zero, and JSBSim evaluates each contact at every step even so
       (about 1-2 us of a 10-15 us step, with three contacts). -->
  <ground_reactions/>

  <propulsion>
    <engine file="F108">
      <feed>0</feed>
      <thruster file="direct">
        <location unit="M"> <x> 16.5 </x> <y> -12.5 </y> <z> -1.5 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
      </thruster>
    </engine>
    <engine file="F108">
      <feed>0</feed>
      <thruster file="direct">
        <location unit="M"> <x> 14.5 </x> <y> -7.6 </y> <z> -1.5 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
      </thruster>
    </engine>
    <engine file="F108">
      <feed>0</feed>
      <thruster file="direct">
        <location unit="M"> <x> 14.5 </x> <y> 7.6 </y> <z> -1.5 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
      </thruster>
    </engine>
    <engine file="F108">
      <feed>0</feed>
      <thruster file="direct">
        <location unit="M"> <x> 16.5 </x> <y> 12.5 </y> <z> -1.5 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
      </thruster>
    </engine>
    <tank type="FUEL">
      <location unit="M"> <x> 19.0 </x> <y> 0 </y> <z> 0 </z> </location>
      <capacity unit="KG"> 90700 </capacity>
      <contents unit="KG"> 53755 </contents>
    </tank>
  </propulsion>

  <flight_control name="KC135 FCS">
      <channel name="Pitch">
        <summer name="elevator-cmd-sum">
          <input>fcs/elevator-cmd-norm</input>
          <input>fcs/pitch-trim-cmd-norm</input>
          <clipto><min>-1</min><max>1</max></clipto>
          <output>fcs/elevator-cmd-sum-norm</output>
        </summer>
        <aerosurface_scale name="elevator-cmd-scale">
          <input>fcs/elevator-cmd-sum-norm</input>
          <range><min>-0.349066</min><max>0.349066</max></range>
          <output>fcs/elevator-cmd-rad</output>
        </aerosurface_scale>
        <!-- -20 to +20 deg, 40 deg/s, time constant 0.10 s -->
        <actuator name="elevator-actuator">
          <input>fcs/elevator-cmd-rad</input>
          <lag>10.0</lag>
          <rate_limit>0.698132</rate_limit>
          <clipto><min>-0.349066</min><max>0.349066</max></clipto>
          <output>fcs/elevator-pos-rad</output>
        </actuator>
      </channel>
      <channel name="Roll">
        <summer name="aileron-cmd-sum">
          <input>fcs/aileron-cmd-norm</input>
          <input>fcs/roll-trim-cmd-norm</input>
          <clipto><min>-1</min><max>1</max></clipto>
          <output>fcs/aileron-cmd-sum-norm</output>
        </summer>
        <aerosurface_scale name="aileron-cmd-scale">
          <input>fcs/aileron-cmd-sum-norm</input>
          <range><min>-0.349066</min><max>0.349066</max></range>
          <output>fcs/aileron-cmd-rad</output>
        </aerosurface_scale>
        <!-- -20 to +20 deg, 40 deg/s, time constant 0.10 s -->
        <actuator name="aileron-actuator">
          <input>fcs/aileron-cmd-rad</input>
          <lag>10.0</lag>
          <rate_limit>0.698132</rate_limit>
          <clipto><min>-0.349066</min><max>0.349066</max></clipto>
          <output>fcs/aileron-pos-rad</output>
        </actuator>
      </channel>
      <channel name="Yaw">
        <summer name="rudder-cmd-sum">
          <input>fcs/rudder-cmd-norm</input>
          <input>fcs/yaw-trim-cmd-norm</input>
          <clipto><min>-1</min><max>1</max></clipto>
          <output>fcs/rudder-cmd-sum-norm</output>
        </summer>
        <aerosurface_scale name="rudder-cmd-scale">
          <input>fcs/rudder-cmd-sum-norm</input>
          <range><min>-0.436332</min><max>0.436332</max></range>
          <output>fcs/rudder-cmd-rad</output>
        </aerosurface_scale>
        <!-- -25 to +25 deg, 40 deg/s, time constant 0.10 s -->
        <actuator name="rudder-actuator">
          <input>fcs/rudder-cmd-rad</input>
          <lag>10.0</lag>
          <rate_limit>0.698132</rate_limit>
          <clipto><min>-0.436332</min><max>0.436332</max></clipto>
          <output>fcs/rudder-pos-rad</output>
        </actuator>
      </channel>
      <channel name="Throttles">
        <actuator name="throttle-actuator-0">
          <input>fcs/throttle-cmd-norm[0]</input>
          <lag>5.0</lag>
          <rate_limit>0.5</rate_limit>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/throttle-pos-norm[0]</output>
        </actuator>
        <actuator name="throttle-actuator-1">
          <input>fcs/throttle-cmd-norm[1]</input>
          <lag>5.0</lag>
          <rate_limit>0.5</rate_limit>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/throttle-pos-norm[1]</output>
        </actuator>
        <actuator name="throttle-actuator-2">
          <input>fcs/throttle-cmd-norm[2]</input>
          <lag>5.0</lag>
          <rate_limit>0.5</rate_limit>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/throttle-pos-norm[2]</output>
        </actuator>
        <actuator name="throttle-actuator-3">
          <input>fcs/throttle-cmd-norm[3]</input>
          <lag>5.0</lag>
          <rate_limit>0.5</rate_limit>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/throttle-pos-norm[3]</output>
        </actuator>
      </channel>
  </flight_control>

  <!-- One function per axis: the coefficient's terms summed, times qbar S (b, c). JSBSim
       evaluates every function and its properties at every step; as separate products
       (each with qbar and S) the terms cost about a third of the model's step. -->
  <aerodynamics>
    <property value="0">aero/wake/dCD</property>
    <property value="0">aero/wake/dCY</property>
    <property value="0">aero/wake/dCL</property>
    <property value="0">aero/wake/dCl</property>
    <property value="0">aero/wake/dCm</property>
    <property value="0">aero/wake/dCn</property>
    <axis name="DRAG">
      <function name="aero/coefficient/CD">
        <description>CD drag: the sum of the terms below (each with its source or assumption) times qbar S</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <sum>
            <!-- CD0: drag at alpha = 0: CD_min 0.020 plus K CL0^2 (estimate, 707/C-135 class) -->
            <value>0.02127</value>
            <!-- CD_alpha: lift-dependent drag, linear part 2 K CL0 CL_alpha (K = 1/(pi A e), e = 0.8) -->
            <product>
              <property>aero/alpha-rad</property>
              <value>0.0848</value>
            </product>
            <!-- CD_alpha2: lift-dependent drag, quadratic part K CL_alpha^2 -->
            <product>
              <property>aero/alpha-rad</property>
              <property>aero/alpha-rad</property>
              <value>1.4125</value>
            </product>
            <!-- CD_beta2: drag due to sideslip (estimate) -->
            <product>
              <property>aero/beta-rad</property>
              <property>aero/beta-rad</property>
              <value>0.25</value>
            </product>
            <!-- CD_de2: drag due to elevator (estimate) -->
            <product>
              <property>fcs/elevator-pos-rad</property>
              <property>fcs/elevator-pos-rad</property>
              <value>0.1</value>
            </product>
            <!-- dCD_wake: CD increment hook (sitl.fdm.set_wake; thesis 2.2.3) -->
            <product>
              <property>aero/wake/dCD</property>
              <value>1.0</value>
            </product>
          </sum>
        </product>
      </function>
    </axis>
    <axis name="SIDE">
      <function name="aero/coefficient/CY">
        <description>CY side force: the sum of the terms below (each with its source or assumption) times qbar S</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <sum>
            <!-- CY_beta: side force due to sideslip (estimate, 747-class scaled) -->
            <product>
              <property>aero/beta-rad</property>
              <value>-0.9</value>
            </product>
            <!-- CY_dr: side force due to rudder (estimate) -->
            <product>
              <property>fcs/rudder-pos-rad</property>
              <value>0.15</value>
            </product>
            <!-- dCY_wake: CY increment hook (sitl.fdm.set_wake; thesis 2.2.3) -->
            <product>
              <property>aero/wake/dCY</property>
              <value>1.0</value>
            </product>
          </sum>
        </product>
      </function>
    </axis>
    <axis name="LIFT">
      <function name="aero/coefficient/CL">
        <description>CL lift: the sum of the terms below (each with its source or assumption) times qbar S</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <sum>
            <!-- CL0: lift at alpha = 0 (wing incidence and camber, estimate) -->
            <value>0.15</value>
            <!-- CL_alpha: lift curve slope at Mach 0.65 (DATCOM/Helmbold for A = 7.0, 35 deg sweep: 4.6 for the wing, plus tail) -->
            <product>
              <property>aero/alpha-rad</property>
              <value>5.0</value>
            </product>
            <!-- CL_q: lift due to pitch rate (estimate) -->
            <product>
              <property>aero/ci2vel</property>
              <property>velocities/q-aero-rad_sec</property>
              <value>5.0</value>
            </product>
            <!-- CL_de: lift due to elevator (estimate) -->
            <product>
              <property>fcs/elevator-pos-rad</property>
              <value>0.35</value>
            </product>
            <!-- dCL_wake: CL increment hook (sitl.fdm.set_wake; thesis 2.2.3) -->
            <product>
              <property>aero/wake/dCL</property>
              <value>1.0</value>
            </product>
          </sum>
        </product>
      </function>
    </axis>
    <axis name="ROLL">
      <function name="aero/coefficient/Cl">
        <description>Cl rolling moment: the sum of the terms below (each with its source or assumption) times qbar S b</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <sum>
            <!-- Cl_beta: dihedral effect, 35 deg sweep and 7 deg dihedral (estimate) -->
            <product>
              <property>aero/beta-rad</property>
              <value>-0.15</value>
            </product>
            <!-- Cl_p: roll damping (estimate) -->
            <product>
              <property>aero/bi2vel</property>
              <property>velocities/p-aero-rad_sec</property>
              <value>-0.35</value>
            </product>
            <!-- Cl_r: roll due to yaw rate (estimate) -->
            <product>
              <property>aero/bi2vel</property>
              <property>velocities/r-aero-rad_sec</property>
              <value>0.15</value>
            </product>
            <!-- Cl_da: roll due to aileron (estimate; + aileron rolls right) -->
            <product>
              <property>fcs/aileron-pos-rad</property>
              <value>0.08</value>
            </product>
            <!-- Cl_dr: roll due to rudder (estimate) -->
            <product>
              <property>fcs/rudder-pos-rad</property>
              <value>0.01</value>
            </product>
            <!-- dCl_wake: Cl increment hook (sitl.fdm.set_wake; thesis 2.2.3) -->
            <product>
              <property>aero/wake/dCl</property>
              <value>1.0</value>
            </product>
          </sum>
        </product>
      </function>
    </axis>
    <axis name="PITCH">
      <function name="aero/coefficient/Cm">
        <description>Cm pitching moment: the sum of the terms below (each with its source or assumption) times qbar S c</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <sum>
            <!-- Cm0: pitching moment at alpha = 0 about the CG (estimate) -->
            <value>0.02</value>
            <!-- Cm_alpha: static stability about the CG, static margin 16% MAC (estimate) -->
            <product>
              <property>aero/alpha-rad</property>
              <value>-0.8</value>
            </product>
            <!-- Cm_q: pitch damping (747-class value) -->
            <product>
              <property>aero/ci2vel</property>
              <property>velocities/q-aero-rad_sec</property>
              <value>-20.0</value>
            </product>
            <!-- Cm_adot: pitch damping due to alpha rate (estimate) -->
            <product>
              <property>aero/ci2vel</property>
              <property>aero/alphadot-rad_sec</property>
              <value>-6.0</value>
            </product>
            <!-- Cm_de: pitching moment due to elevator (estimate; + elevator = nose down) -->
            <product>
              <property>fcs/elevator-pos-rad</property>
              <value>-1.3</value>
            </product>
            <!-- dCm_wake: Cm increment hook (sitl.fdm.set_wake; thesis 2.2.3) -->
            <product>
              <property>aero/wake/dCm</property>
              <value>1.0</value>
            </product>
          </sum>
        </product>
      </function>
    </axis>
    <axis name="YAW">
      <function name="aero/coefficient/Cn">
        <description>Cn yawing moment: the sum of the terms below (each with its source or assumption) times qbar S b</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <sum>
            <!-- Cn_beta: weathercock stability (estimate, 747-class) -->
            <product>
              <property>aero/beta-rad</property>
              <value>0.14</value>
            </product>
            <!-- Cn_p: yaw due to roll rate (estimate) -->
            <product>
              <property>aero/bi2vel</property>
              <property>velocities/p-aero-rad_sec</property>
              <value>-0.05</value>
            </product>
            <!-- Cn_r: yaw damping (estimate) -->
            <product>
              <property>aero/bi2vel</property>
              <property>velocities/r-aero-rad_sec</property>
              <value>-0.25</value>
            </product>
            <!-- Cn_da: adverse yaw due to aileron (estimate) -->
            <product>
              <property>fcs/aileron-pos-rad</property>
              <value>-0.005</value>
            </product>
            <!-- Cn_dr: yaw due to rudder (estimate; + rudder = nose left) -->
            <product>
              <property>fcs/rudder-pos-rad</property>
              <value>-0.1</value>
            </product>
            <!-- dCn_wake: Cn increment hook (sitl.fdm.set_wake; thesis 2.2.3) -->
            <product>
              <property>aero/wake/dCn</property>
              <value>1.0</value>
            </product>
          </sum>
        </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
