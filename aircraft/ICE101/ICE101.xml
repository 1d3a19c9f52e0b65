<?xml version="1.0"?>
<!--
  ICE-101: Lockheed Martin / USAF Wright Laboratory "Innovative Control Effectors" concept,
  a tailless 65 deg leading-edge-sweep delta, single-engine land-based multirole fighter.
  JSBSim model written for this project (machine-vision flight control SITL; thesis 2.2.1,
  eq 3-4). Frames: JSBSim structural frame (x aft, y right, z up), metres.

  SOURCES
    [1] K. M. Dorsett, D. R. Mehl, "Innovative Control Effectors (ICE)", WL-TR-96-3043,
        Wright Laboratory, 1996: configuration, effector suite (all-moving tips, elevons,
        leading-edge flaps, pitch flap, spoiler-slot deflectors), wind-tunnel trends.
    [2] K. M. Dorsett, S. P. Fears, H. P. Houlden, "Innovative Control Effectors (ICE)
        Phase II", WL-TR-97-3059, 1997: effector interactions and deflection ranges.
    [3] Thesis (machine-vision-flight-control-thesis), 2.2.1 and Table 13: refuelling trim
        Mach 0.65, H = 6000 m, V = 205 m/s, alpha = theta = 0.077 rad.
    [4] Reference geometry as recalled from [1]: S_ref = 808.6 ft^2 (75.12 m^2),
        b_ref = 37.5 ft (11.43 m), c_ref = 28.75 ft (8.763 m).

  ASSUMPTIONS AND ESTIMATES (no tabulated data of [1]/[2] were available to this project;
  every coefficient below is an ENGINEERING ESTIMATE consistent with the published trends)
    - Mass 17,300 kg (empty 13,000 kg + 4,300 kg fuel), mid-mission, chosen inside the class
      of single-engine multirole fighters so that the trim alpha is close to Table 13.
      Fuel burn is frozen by the simulator (sitl.fdm) so the trim stays valid.
    - Inertia from F-16-class radii of gyration scaled by mass, span and length:
      Ixx 40,000, Iyy 107,000, Izz 142,000 kg m^2; Ixz neglected (small for a flat delta).
    - Aerodynamics: linear derivatives about the refuelling condition (valid roughly for
      Mach 0.5-0.8, |alpha| < 12 deg, |beta| < 8 deg); no Mach tables.
      CL_alpha 2.1/rad (slender-wing theory pi A/2 = 2.7 for A = 1.74, reduced for the
      low-alpha, attached-flow regime); CD = 0.016 + 1.47 alpha^2.
    - Static margin: the ICE 101 was designed with relaxed longitudinal stability and is
      directionally unstable without augmentation [1]. Here the CG is placed for a small
      positive margin (Cm_alpha = -0.08/rad, about 4% MAC) and Cn_beta = +0.010/rad (weakly
      stable) so that the bare airframe is flyable open loop in the SITL. To reproduce the
      published instability, change aero/coefficient/Cm_alpha and Cn_beta.
    - Effectors (each a separate FCS channel fcs/<name>-cmd-norm -> fcs/<name>-pos-rad
      behind a first-order actuator with rate and position limits):
        tee-r, tee-l  trailing-edge elevons   -30..+30 deg (TE down +), 100 deg/s
        pf            pitch flap              -30..+30 deg (TE down +), 100 deg/s
        amt-r, amt-l  all-moving tips           0..60 deg (one-sided), 90 deg/s;
                      yaw toward the deflected side, with roll and pitch coupling [1]
        lef-l, lef-r  leading-edge flaps        0..40 deg (down +), 40 deg/s
        ssd-l, ssd-r  spoiler-slot deflectors   0..60 deg (one-sided), 120 deg/s;
                      roll toward the deflected side, drag and lift loss [1]
      Deflection ranges follow [2]; rates and time constants (0.05 s; LEF 0.1 s) are
      estimates for electro-hydrostatic actuators. Effectiveness values are estimates.
      Normalized command: -1..1 maps to the two-sided range, 0..1 to the one-sided ones.
    - The JSBSim pilot channels fcs/elevator-cmd-norm and pitch-trim-cmd-norm (+ = nose down), aileron-cmd-norm
      (+ = roll right) and rudder-cmd-norm (+ = nose left) are mixed onto the surfaces only
      so that JSBSim's trim routine has its usual controls; sitl.fdm moves the trimmed
      values into the per-surface channels after trimming and zeroes the pilot channels.
    - Wake hook: aero/wake/dCD, dCY, dCL, dCl, dCm, dCn are coefficient increments added on
      each axis (thesis 2.2.3 models the tanker wake this way); 0 unless sitl.fdm sets them.
    - Engine: one F100-class turbofan (../engine/F100.xml) on the body axis through the CG.
-->
<fdm_config name="ICE101" version="2.0" release="ALPHA">
  <fileheader>
    <author>mvfc project</author>
    <filecreationdate>2026-12-12</filecreationdate>
    <description>ICE-101 tailless delta with innovative control effectors (estimated data)</description>
    <reference refID="WL-TR-96-3043" author="Dorsett, Mehl" title="Innovative Control Effectors (ICE)" date="1996"/>
    <reference refID="WL-TR-97-3059" author="Dorsett, Fears, Houlden" title="Innovative Control Effectors (ICE) Phase II" date="1997"/>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 75.12 </wingarea>
    <wingspan unit="M"> 11.43 </wingspan>
    <chord unit="M"> 8.763 </chord>
    <htailarea unit="M2"> 0 </htailarea>
    <htailarm unit="M"> 0 </htailarm>
    <vtailarea unit="M2"> 0 </vtailarea>
    <vtailarm unit="M"> 0 </vtailarm>
    <!-- moment reference centre at the CG: the moment coefficients are about the CG -->
    <location name="AERORP" unit="M"> <x> 8.0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 3.5 </x> <y> 0 </y> <z> 0.8 </z> </location>
    <location name="VRP" unit="M"> <x> 8.0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <ixx unit="KG*M2"> 40000 </ixx>
    <iyy unit="KG*M2"> 107000 </iyy>
    <izz unit="KG*M2"> 142000 </izz>
    <ixz unit="KG*M2"> 0 </ixz>
    <emptywt unit="KG"> 13000 </emptywt>
    <location name="CG" unit="M"> <x> 8.0 </x> <y> 0 </y> <z> 0 </z> </location>
  </mass_balance>

  <!-- No landing gear: this SITL flies only airborne, at the refuelling condition, where
       contact forces are zero, and JSBSim evaluates each contact at every step even so
       (about 1-2 us of a 10-15 us step, with three contacts). -->
  <ground_reactions/>

  <propulsion>
    <engine file="F100">
      <feed>0</feed>
      <thruster file="direct">
        <location unit="M"> <x> 13.0 </x> <y> 0 </y> <z> 0 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
      </thruster>
    </engine>
    <tank type="FUEL">
      <location unit="M"> <x> 8.0 </x> <y> 0 </y> <z> 0 </z> </location>
      <capacity unit="KG"> 5500 </capacity>
      <contents unit="KG"> 4300 </contents>
    </tank>
  </propulsion>

  <flight_control name="ICE101 effectors">
    <!-- per-effector command channels (normalized), written by sitl.fdm -->
    <property value="0">fcs/tee-r-cmd-norm</property>
    <property value="0">fcs/tee-l-cmd-norm</property>
    <property value="0">fcs/pf-cmd-norm</property>
    <property value="0">fcs/amt-r-cmd-norm</property>
    <property value="0">fcs/amt-l-cmd-norm</property>
    <property value="0">fcs/lef-l-cmd-norm</property>
    <property value="0">fcs/lef-r-cmd-norm</property>
    <property value="0">fcs/ssd-l-cmd-norm</property>
    <property value="0">fcs/ssd-r-cmd-norm</property>
      <channel name="Effector command mixing (pilot trim channels onto the surfaces)">
        <summer name="tee-r-cmd-sum">
          <input>fcs/tee-r-cmd-norm</input>
          <input>fcs/elevator-cmd-norm</input>
          <input>fcs/pitch-trim-cmd-norm</input>
          <input>-fcs/aileron-cmd-norm</input>
          <clipto><min>-1</min><max>1</max></clipto>
          <output>fcs/tee-r-cmd-sum-norm</output>
        </summer>
        <pure_gain name="tee-r-cmd-scale">
          <input>fcs/tee-r-cmd-sum-norm</input>
          <gain>0.523599</gain>  <!-- 30 deg full scale -->
          <output>fcs/tee-r-cmd-rad</output>
        </pure_gain>
        <summer name="tee-l-cmd-sum">
          <input>fcs/tee-l-cmd-norm</input>
          <input>fcs/elevator-cmd-norm</input>
          <input>fcs/pitch-trim-cmd-norm</input>
          <input>fcs/aileron-cmd-norm</input>
          <clipto><min>-1</min><max>1</max></clipto>
          <output>fcs/tee-l-cmd-sum-norm</output>
        </summer>
        <pure_gain name="tee-l-cmd-scale">
          <input>fcs/tee-l-cmd-sum-norm</input>
          <gain>0.523599</gain>  <!-- 30 deg full scale -->
          <output>fcs/tee-l-cmd-rad</output>
        </pure_gain>
        <summer name="pf-cmd-sum">
          <input>fcs/pf-cmd-norm</input>
          <input>fcs/elevator-cmd-norm</input>
          <input>fcs/pitch-trim-cmd-norm</input>
          <clipto><min>-1</min><max>1</max></clipto>
          <output>fcs/pf-cmd-sum-norm</output>
        </summer>
        <pure_gain name="pf-cmd-scale">
          <input>fcs/pf-cmd-sum-norm</input>
          <gain>0.523599</gain>  <!-- 30 deg full scale -->
          <output>fcs/pf-cmd-rad</output>
        </pure_gain>
        <summer name="amt-r-cmd-sum">
          <input>fcs/amt-r-cmd-norm</input>
          <input>-fcs/rudder-cmd-norm</input>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/amt-r-cmd-sum-norm</output>
        </summer>
        <pure_gain name="amt-r-cmd-scale">
          <input>fcs/amt-r-cmd-sum-norm</input>
          <gain>1.047198</gain>  <!-- 60 deg full scale -->
          <output>fcs/amt-r-cmd-rad</output>
        </pure_gain>
        <summer name="amt-l-cmd-sum">
          <input>fcs/amt-l-cmd-norm</input>
          <input>fcs/rudder-cmd-norm</input>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/amt-l-cmd-sum-norm</output>
        </summer>
        <pure_gain name="amt-l-cmd-scale">
          <input>fcs/amt-l-cmd-sum-norm</input>
          <gain>1.047198</gain>  <!-- 60 deg full scale -->
          <output>fcs/amt-l-cmd-rad</output>
        </pure_gain>
        <summer name="lef-l-cmd-sum">
          <input>fcs/lef-l-cmd-norm</input>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/lef-l-cmd-sum-norm</output>
        </summer>
        <pure_gain name="lef-l-cmd-scale">
          <input>fcs/lef-l-cmd-sum-norm</input>
          <gain>0.698132</gain>  <!-- 40 deg full scale -->
          <output>fcs/lef-l-cmd-rad</output>
        </pure_gain>
        <summer name="lef-r-cmd-sum">
          <input>fcs/lef-r-cmd-norm</input>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/lef-r-cmd-sum-norm</output>
        </summer>
        <pure_gain name="lef-r-cmd-scale">
          <input>fcs/lef-r-cmd-sum-norm</input>
          <gain>0.698132</gain>  <!-- 40 deg full scale -->
          <output>fcs/lef-r-cmd-rad</output>
        </pure_gain>
        <summer name="ssd-l-cmd-sum">
          <input>fcs/ssd-l-cmd-norm</input>
          <input>-fcs/aileron-cmd-norm</input>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/ssd-l-cmd-sum-norm</output>
        </summer>
        <pure_gain name="ssd-l-cmd-scale">
          <input>fcs/ssd-l-cmd-sum-norm</input>
          <gain>1.047198</gain>  <!-- 60 deg full scale -->
          <output>fcs/ssd-l-cmd-rad</output>
        </pure_gain>
        <summer name="ssd-r-cmd-sum">
          <input>fcs/ssd-r-cmd-norm</input>
          <input>fcs/aileron-cmd-norm</input>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/ssd-r-cmd-sum-norm</output>
        </summer>
        <pure_gain name="ssd-r-cmd-scale">
          <input>fcs/ssd-r-cmd-sum-norm</input>
          <gain>1.047198</gain>  <!-- 60 deg full scale -->
          <output>fcs/ssd-r-cmd-rad</output>
        </pure_gain>
      </channel>
      <channel name="Actuators (first-order lag, rate limit, position limit)">
        <actuator name="throttle-actuator">
          <input>fcs/throttle-cmd-norm[0]</input>
          <lag>5.0</lag>
          <rate_limit>1.0</rate_limit>
          <clipto><min>0</min><max>1</max></clipto>
          <output>fcs/throttle-pos-norm[0]</output>
        </actuator>
        <!-- trailing-edge elevon, right: -30 to +30 deg, 100 deg/s, time constant 0.05 s -->
        <actuator name="tee-r-actuator">
          <input>fcs/tee-r-cmd-rad</input>
          <lag>20.0</lag>
          <rate_limit>1.745329</rate_limit>
          <clipto><min>-0.523599</min><max>0.523599</max></clipto>
          <output>fcs/tee-r-pos-rad</output>
        </actuator>
        <!-- trailing-edge elevon, left: -30 to +30 deg, 100 deg/s, time constant 0.05 s -->
        <actuator name="tee-l-actuator">
          <input>fcs/tee-l-cmd-rad</input>
          <lag>20.0</lag>
          <rate_limit>1.745329</rate_limit>
          <clipto><min>-0.523599</min><max>0.523599</max></clipto>
          <output>fcs/tee-l-pos-rad</output>
        </actuator>
        <!-- pitch flap: -30 to +30 deg, 100 deg/s, time constant 0.05 s -->
        <actuator name="pf-actuator">
          <input>fcs/pf-cmd-rad</input>
          <lag>20.0</lag>
          <rate_limit>1.745329</rate_limit>
          <clipto><min>-0.523599</min><max>0.523599</max></clipto>
          <output>fcs/pf-pos-rad</output>
        </actuator>
        <!-- all-moving tip, right: +0 to +60 deg, 90 deg/s, time constant 0.05 s -->
        <actuator name="amt-r-actuator">
          <input>fcs/amt-r-cmd-rad</input>
          <lag>20.0</lag>
          <rate_limit>1.570796</rate_limit>
          <clipto><min>0.000000</min><max>1.047198</max></clipto>
          <output>fcs/amt-r-pos-rad</output>
        </actuator>
        <!-- all-moving tip, left: +0 to +60 deg, 90 deg/s, time constant 0.05 s -->
        <actuator name="amt-l-actuator">
          <input>fcs/amt-l-cmd-rad</input>
          <lag>20.0</lag>
          <rate_limit>1.570796</rate_limit>
          <clipto><min>0.000000</min><max>1.047198</max></clipto>
          <output>fcs/amt-l-pos-rad</output>
        </actuator>
        <!-- leading-edge flap, left: +0 to +40 deg, 40 deg/s, time constant 0.10 s -->
        <actuator name="lef-l-actuator">
          <input>fcs/lef-l-cmd-rad</input>
          <lag>10.0</lag>
          <rate_limit>0.698132</rate_limit>
          <clipto><min>0.000000</min><max>0.698132</max></clipto>
          <output>fcs/lef-l-pos-rad</output>
        </actuator>
        <!-- leading-edge flap, right: +0 to +40 deg, 40 deg/s, time constant 0.10 s -->
        <actuator name="lef-r-actuator">
          <input>fcs/lef-r-cmd-rad</input>
          <lag>10.0</lag>
          <rate_limit>0.698132</rate_limit>
          <clipto><min>0.000000</min><max>0.698132</max></clipto>
          <output>fcs/lef-r-pos-rad</output>
        </actuator>
        <!-- spoiler-slot deflector, left: +0 to +60 deg, 120 deg/s, time constant 0.05 s -->
        <actuator name="ssd-l-actuator">
          <input>fcs/ssd-l-cmd-rad</input>
          <lag>20.0</lag>
          <rate_limit>2.094395</rate_limit>
          <clipto><min>0.000000</min><max>1.047198</max></clipto>
          <output>fcs/ssd-l-pos-rad</output>
        </actuator>
        <!-- spoiler-slot deflector, right: +0 to +60 deg, 120 deg/s, time constant 0.05 s -->
        <actuator name="ssd-r-actuator">
          <input>fcs/ssd-r-cmd-rad</input>
          <lag>20.0</lag>
          <rate_limit>2.094395</rate_limit>
          <clipto><min>0.000000</min><max>1.047198</max></clipto>
          <output>fcs/ssd-r-pos-rad</output>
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
            <!-- CD0: zero-lift drag, clean, internal carriage (estimate) -->
            <value>0.016</value>
            <!-- CD_alpha2: lift-dependent drag, CD = k alpha^2, k = 0.7 CL_alpha (30% leading-edge suction, estimate) -->
            <product>
              <property>aero/alpha-rad</property>
              <property>aero/alpha-rad</property>
              <value>1.47</value>
            </product>
            <!-- CD_beta2: drag due to sideslip (estimate) -->
            <product>
              <property>aero/beta-rad</property>
              <property>aero/beta-rad</property>
              <value>0.3</value>
            </product>
            <!-- CD_teer: drag due to tee-r (quadratic) -->
            <product>
              <property>fcs/tee-r-pos-rad</property>
              <property>fcs/tee-r-pos-rad</property>
              <value>0.25</value>
            </product>
            <!-- CD_teel: drag due to tee-l (quadratic) -->
            <product>
              <property>fcs/tee-l-pos-rad</property>
              <property>fcs/tee-l-pos-rad</property>
              <value>0.25</value>
            </product>
            <!-- CD_pf: drag due to pf (quadratic) -->
            <product>
              <property>fcs/pf-pos-rad</property>
              <property>fcs/pf-pos-rad</property>
              <value>0.2</value>
            </product>
            <!-- CD_amtr: drag due to amt-r (linear, one-sided surface) -->
            <product>
              <property>fcs/amt-r-pos-rad</property>
              <value>0.06</value>
            </product>
            <!-- CD_amtl: drag due to amt-l (linear, one-sided surface) -->
            <product>
              <property>fcs/amt-l-pos-rad</property>
              <value>0.06</value>
            </product>
            <!-- CD_lefl: drag due to lef-l (quadratic) -->
            <product>
              <property>fcs/lef-l-pos-rad</property>
              <property>fcs/lef-l-pos-rad</property>
              <value>0.05</value>
            </product>
            <!-- CD_lefr: drag due to lef-r (quadratic) -->
            <product>
              <property>fcs/lef-r-pos-rad</property>
              <property>fcs/lef-r-pos-rad</property>
              <value>0.05</value>
            </product>
            <!-- CD_ssdl: drag due to ssd-l (linear, one-sided surface) -->
            <product>
              <property>fcs/ssd-l-pos-rad</property>
              <value>0.05</value>
            </product>
            <!-- CD_ssdr: drag due to ssd-r (linear, one-sided surface) -->
            <product>
              <property>fcs/ssd-r-pos-rad</property>
              <value>0.05</value>
            </product>
            <!-- dCD_wake: CD increment from the tanker wake (set by sitl.fdm; thesis 2.2.3) -->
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
            <!-- CY_beta: side force due to sideslip, no vertical tail (estimate) -->
            <product>
              <property>aero/beta-rad</property>
              <value>-0.25</value>
            </product>
            <!-- CY_amtr: CY due to amt-r -->
            <product>
              <property>fcs/amt-r-pos-rad</property>
              <value>0.03</value>
            </product>
            <!-- CY_amtl: CY due to amt-l -->
            <product>
              <property>fcs/amt-l-pos-rad</property>
              <value>-0.03</value>
            </product>
            <!-- dCY_wake: CY increment from the tanker wake (set by sitl.fdm; thesis 2.2.3) -->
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
            <!-- CL_alpha: lift curve slope of the 65 deg delta at Mach 0.65 (estimate: slender-wing pi A/2 = 2.7 less compressibility and thickness effects) -->
            <product>
              <property>aero/alpha-rad</property>
              <value>2.1</value>
            </product>
            <!-- CL_q: lift due to pitch rate (estimate) -->
            <product>
              <property>aero/ci2vel</property>
              <property>velocities/q-aero-rad_sec</property>
              <value>1.5</value>
            </product>
            <!-- CL_teer: CL due to tee-r -->
            <product>
              <property>fcs/tee-r-pos-rad</property>
              <value>0.3</value>
            </product>
            <!-- CL_teel: CL due to tee-l -->
            <product>
              <property>fcs/tee-l-pos-rad</property>
              <value>0.3</value>
            </product>
            <!-- CL_pf: CL due to pf -->
            <product>
              <property>fcs/pf-pos-rad</property>
              <value>0.1</value>
            </product>
            <!-- CL_amtr: CL due to amt-r -->
            <product>
              <property>fcs/amt-r-pos-rad</property>
              <value>-0.03</value>
            </product>
            <!-- CL_amtl: CL due to amt-l -->
            <product>
              <property>fcs/amt-l-pos-rad</property>
              <value>-0.03</value>
            </product>
            <!-- CL_lefl: CL due to lef-l -->
            <product>
              <property>fcs/lef-l-pos-rad</property>
              <value>0.04</value>
            </product>
            <!-- CL_lefr: CL due to lef-r -->
            <product>
              <property>fcs/lef-r-pos-rad</property>
              <value>0.04</value>
            </product>
            <!-- CL_ssdl: CL due to ssd-l -->
            <product>
              <property>fcs/ssd-l-pos-rad</property>
              <value>-0.06</value>
            </product>
            <!-- CL_ssdr: CL due to ssd-r -->
            <product>
              <property>fcs/ssd-r-pos-rad</property>
              <value>-0.06</value>
            </product>
            <!-- dCL_wake: CL increment from the tanker wake (set by sitl.fdm; thesis 2.2.3) -->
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
            <!-- Cl_beta: dihedral effect of the swept delta (estimate) -->
            <product>
              <property>aero/beta-rad</property>
              <value>-0.06</value>
            </product>
            <!-- Cl_p: roll damping (estimate, slender delta) -->
            <product>
              <property>aero/bi2vel</property>
              <property>velocities/p-aero-rad_sec</property>
              <value>-0.25</value>
            </product>
            <!-- Cl_r: roll due to yaw rate (estimate, about CL/2) -->
            <product>
              <property>aero/bi2vel</property>
              <property>velocities/r-aero-rad_sec</property>
              <value>0.08</value>
            </product>
            <!-- Cl_teer: Cl due to tee-r -->
            <product>
              <property>fcs/tee-r-pos-rad</property>
              <value>-0.06</value>
            </product>
            <!-- Cl_teel: Cl due to tee-l -->
            <product>
              <property>fcs/tee-l-pos-rad</property>
              <value>0.06</value>
            </product>
            <!-- Cl_amtr: Cl due to amt-r -->
            <product>
              <property>fcs/amt-r-pos-rad</property>
              <value>0.02</value>
            </product>
            <!-- Cl_amtl: Cl due to amt-l -->
            <product>
              <property>fcs/amt-l-pos-rad</property>
              <value>-0.02</value>
            </product>
            <!-- Cl_lefl: Cl due to lef-l -->
            <product>
              <property>fcs/lef-l-pos-rad</property>
              <value>0.01</value>
            </product>
            <!-- Cl_lefr: Cl due to lef-r -->
            <product>
              <property>fcs/lef-r-pos-rad</property>
              <value>-0.01</value>
            </product>
            <!-- Cl_ssdl: Cl due to ssd-l -->
            <product>
              <property>fcs/ssd-l-pos-rad</property>
              <value>-0.05</value>
            </product>
            <!-- Cl_ssdr: Cl due to ssd-r -->
            <product>
              <property>fcs/ssd-r-pos-rad</property>
              <value>0.05</value>
            </product>
            <!-- dCl_wake: Cl increment from the tanker wake (set by sitl.fdm; thesis 2.2.3) -->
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
            <!-- Cm0: pitching moment at zero alpha about the CG (estimate) -->
            <value>0.004</value>
            <!-- Cm_alpha: static pitch stability about the CG: about 4% MAC margin (assumption, see header) -->
            <product>
              <property>aero/alpha-rad</property>
              <value>-0.08</value>
            </product>
            <!-- Cm_q: pitch damping, tailless (estimate) -->
            <product>
              <property>aero/ci2vel</property>
              <property>velocities/q-aero-rad_sec</property>
              <value>-1.2</value>
            </product>
            <!-- Cm_teer: Cm due to tee-r -->
            <product>
              <property>fcs/tee-r-pos-rad</property>
              <value>-0.12</value>
            </product>
            <!-- Cm_teel: Cm due to tee-l -->
            <product>
              <property>fcs/tee-l-pos-rad</property>
              <value>-0.12</value>
            </product>
            <!-- Cm_pf: Cm due to pf -->
            <product>
              <property>fcs/pf-pos-rad</property>
              <value>-0.06</value>
            </product>
            <!-- Cm_amtr: Cm due to amt-r -->
            <product>
              <property>fcs/amt-r-pos-rad</property>
              <value>0.01</value>
            </product>
            <!-- Cm_amtl: Cm due to amt-l -->
            <product>
              <property>fcs/amt-l-pos-rad</property>
              <value>0.01</value>
            </product>
            <!-- Cm_lefl: Cm due to lef-l -->
            <product>
              <property>fcs/lef-l-pos-rad</property>
              <value>0.02</value>
            </product>
            <!-- Cm_lefr: Cm due to lef-r -->
            <product>
              <property>fcs/lef-r-pos-rad</property>
              <value>0.02</value>
            </product>
            <!-- Cm_ssdl: Cm due to ssd-l -->
            <product>
              <property>fcs/ssd-l-pos-rad</property>
              <value>0.005</value>
            </product>
            <!-- Cm_ssdr: Cm due to ssd-r -->
            <product>
              <property>fcs/ssd-r-pos-rad</property>
              <value>0.005</value>
            </product>
            <!-- dCm_wake: Cm increment from the tanker wake (set by sitl.fdm; thesis 2.2.3) -->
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
            <!-- Cn_beta: weathercock stability (assumption, see header: published bare airframe is slightly unstable) -->
            <product>
              <property>aero/beta-rad</property>
              <value>0.01</value>
            </product>
            <!-- Cn_p: yaw due to roll rate (estimate) -->
            <product>
              <property>aero/bi2vel</property>
              <property>velocities/p-aero-rad_sec</property>
              <value>-0.02</value>
            </product>
            <!-- Cn_r: yaw damping, no vertical tail (estimate) -->
            <product>
              <property>aero/bi2vel</property>
              <property>velocities/r-aero-rad_sec</property>
              <value>-0.1</value>
            </product>
            <!-- Cn_teer: Cn due to tee-r -->
            <product>
              <property>fcs/tee-r-pos-rad</property>
              <value>0.006</value>
            </product>
            <!-- Cn_teel: Cn due to tee-l -->
            <product>
              <property>fcs/tee-l-pos-rad</property>
              <value>-0.006</value>
            </product>
            <!-- Cn_amtr: Cn due to amt-r -->
            <product>
              <property>fcs/amt-r-pos-rad</property>
              <value>0.06</value>
            </product>
            <!-- Cn_amtl: Cn due to amt-l -->
            <product>
              <property>fcs/amt-l-pos-rad</property>
              <value>-0.06</value>
            </product>
            <!-- Cn_lefl: Cn due to lef-l -->
            <product>
              <property>fcs/lef-l-pos-rad</property>
              <value>-0.004</value>
            </product>
            <!-- Cn_lefr: Cn due to lef-r -->
            <product>
              <property>fcs/lef-r-pos-rad</property>
              <value>0.004</value>
            </product>
            <!-- Cn_ssdl: Cn due to ssd-l -->
            <product>
              <property>fcs/ssd-l-pos-rad</property>
              <value>-0.02</value>
            </product>
            <!-- Cn_ssdr: Cn due to ssd-r -->
            <product>
              <property>fcs/ssd-r-pos-rad</property>
              <value>0.02</value>
            </product>
            <!-- dCn_wake: Cn increment from the tanker wake (set by sitl.fdm; thesis 2.2.3) -->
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
