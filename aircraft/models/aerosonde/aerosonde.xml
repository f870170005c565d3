<?xml version="1.0"?>
<!--
  Aerosonde UAV for JSBSim, a model of this project's own.

  Every aerodynamic, mass and geometry number is from Beard and McLain, "Small Unmanned Aircraft:
  Theory and Practice" (Princeton, 2012), Appendix E (the Aerosonde's parameters), with the
  aerodynamic model of their section 4.4: lift and drag in the stability (wind) axes, the stall
  blended by a sigmoid (M = 50, alpha0 = 0.4712 rad) into flat-plate lift, drag as parasitic plus
  induced, CD(alpha) = CD_p + (CL0 + CL_alpha alpha)^2 / (pi e AR). The two tables below are
  printed by make_tables.py beside this file. Rate derivatives multiply c / 2V and b / 2V
  (JSBSim's aero/ci2vel and aero/bi2vel), as in the book.

  Not from the book (this model's choices, each said where it is made): the propulsion, the
  surface travel (+-20 deg), the contact points (crash detection only) and the reference points
  (centre of gravity, aerodynamic reference and thrust line all at the origin of the structural
  frame, so that the book's moment coefficients about the centre of gravity apply unchanged).
  The propulsion is the thrust of an APC 18x8E propeller on a 2207 W electric motor (the pair of
  the Rascal 110, whose files JSBSim ships), tabulated from the propeller's measured coefficients
  by make_tables.py, in place of the book's momentum model. JSBSim's own propeller model is not
  used: its trim restarts the propeller from rest, where an electric motor's torque P / omega is
  unbounded, and fails ("udot doesn't appear to be trimmable"); a propeller heavy enough to trim
  (0.1 kg m^2) makes gyroscopic moments that JSBSim's 120 Hz integration cannot hold. The table
  has no propeller torque, no gyroscopic moment and no density correction.

  Sign conventions, as the c172x's and as the flight stack assumes: +aileron -> +p (Cl_da > 0),
  +elevator -> -q (Cm_de < 0), +rudder -> -r (Cn_dr < 0).
-->
<fdm_config name="aerosonde" version="2.0" release="ALPHA">

  <fileheader>
    <author>so3-swarm</author>
    <description>Aerosonde UAV from Beard and McLain (2012), Appendix E</description>
    <reference refID="Beard2012" author="R. W. Beard, T. W. McLain"
               title="Small Unmanned Aircraft: Theory and Practice" date="2012"/>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 0.55 </wingarea>
    <wingspan unit="M"> 2.8956 </wingspan>
    <chord unit="M"> 0.18994 </chord>
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> -0.3 </x> <y> 0 </y> <z> 0.05 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <!-- Beard and McLain's J = [Jx 0 -Jxz; 0 Jy 0; -Jxz 0 Jz], JSBSim's convention too -->
    <ixx unit="KG*M2"> 0.8244 </ixx>
    <iyy unit="KG*M2"> 1.135 </iyy>
    <izz unit="KG*M2"> 1.759 </izz>
    <ixz unit="KG*M2"> 0.1204 </ixz>
    <!-- 13.5 kg in all: 13.4 kg empty and the 0.1 kg the electric engine's feed tank holds -->
    <emptywt unit="KG"> 13.4 </emptywt>
    <location name="CG" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </mass_balance>

  <ground_reactions>
    <!-- contact points below the fuselage: they make ground contact a crash, nothing more -->
    <contact type="STRUCTURE" name="NOSE">
      <location unit="M"> <x> -0.6 </x> <y> 0 </y> <z> -0.2 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="LEFT_WING">
      <location unit="M"> <x> 0.1 </x> <y> -1.4 </y> <z> 0 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="RIGHT_WING">
      <location unit="M"> <x> 0.1 </x> <y> 1.4 </y> <z> 0 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="TAIL">
      <location unit="M"> <x> 1.2 </x> <y> 0 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion>
    <!-- the throttle's engine (engine/aerosonde_motor.xml: no thrust of its own) -->
    <engine file="aerosonde_motor">
      <feed>0</feed>
      <thruster file="direct">
        <location unit="M"> <x> -0.55 </x> <y> 0 </y> <z> 0 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
      </thruster>
    </engine>
    <tank type="FUEL">
      <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <capacity unit="KG"> 0.1 </capacity>
      <contents unit="KG"> 0.1 </contents>
    </tank>
  </propulsion>

  <external_reactions>
    <!-- the propeller's thrust, along the body x axis through the centre of gravity; its
         magnitude (lbf) is set by the flight control's "propeller" function -->
    <force name="propeller" frame="BODY">
      <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <direction> <x> 1 </x> <y> 0 </y> <z> 0 </z> </direction>
    </force>
  </external_reactions>

  <flight_control name="aerosonde">
    <channel name="Pitch">
      <summer name="fcs/pitch-trim-sum">
        <input>fcs/elevator-cmd-norm</input>
        <input>fcs/pitch-trim-cmd-norm</input>
        <clipto> <min> -1 </min> <max> 1 </max> </clipto>
      </summer>
      <!-- +-20 deg of travel (this model's choice) -->
      <aerosurface_scale name="fcs/elevator-control">
        <input>fcs/pitch-trim-sum</input>
        <range> <min> -0.349 </min> <max> 0.349 </max> </range>
        <output>fcs/elevator-pos-rad</output>
      </aerosurface_scale>
    </channel>
    <channel name="Roll">
      <summer name="fcs/roll-trim-sum">
        <input>fcs/aileron-cmd-norm</input>
        <input>fcs/roll-trim-cmd-norm</input>
        <clipto> <min> -1 </min> <max> 1 </max> </clipto>
      </summer>
      <aerosurface_scale name="fcs/aileron-control">
        <input>fcs/roll-trim-sum</input>
        <range> <min> -0.349 </min> <max> 0.349 </max> </range>
        <output>fcs/left-aileron-pos-rad</output>
      </aerosurface_scale>
    </channel>
    <channel name="Yaw">
      <summer name="fcs/rudder-command-sum">
        <input>fcs/rudder-cmd-norm</input>
        <input>fcs/yaw-trim-cmd-norm</input>
        <clipto> <min> -1 </min> <max> 1 </max> </clipto>
      </summer>
      <aerosurface_scale name="fcs/rudder-control">
        <input>fcs/rudder-command-sum</input>
        <range> <min> -0.349 </min> <max> 0.349 </max> </range>
        <output>fcs/rudder-pos-rad</output>
      </aerosurface_scale>
    </channel>
    <channel name="Propulsion">
      <!-- Thrust (lbf) of an APC 18x8E propeller driven by a 2207.27 W electric motor, against
           true airspeed (ft/s, rows) and throttle as the motor's power fraction (columns), at
           sea-level density: printed by make_tables.py from APC's PER3 coefficients as JSBSim
           ships them (engine/APC_18x8E.xml). No propeller torque or gyroscopic moment. -->
      <fcs_function name="propulsion/propeller-thrust-lbs">
        <function>
          <table>
            <independentVar lookup="row">velocities/vt-fps</independentVar>
            <independentVar lookup="column">fcs/throttle-cmd-norm</independentVar>
            <tableData>
             0.00     0.05     0.10     0.15     0.20     0.30     0.40     0.50     0.60     0.80     1.00
    0.00    0.000    3.212    5.098    6.680    8.093   10.605   12.847   14.907   16.834   20.393   23.664
   16.40    0.000    2.461    4.150    5.596    6.902    9.244   11.350   13.292   15.114   18.494   21.614
   32.81    0.000    1.763    3.237    4.530    5.718    7.878    9.843   11.656   13.382   16.598   19.579
   49.21    0.000    1.179    2.426    3.564    4.609    6.584    8.394   10.089   11.702   14.723   17.553
   59.06    0.000    0.879    1.993    3.043    4.022    5.858    7.556    9.188   10.741   13.641   16.366
   65.62    0.000    0.694    1.725    2.706    3.651    5.409    7.050    8.589   10.088   12.946   15.597
   72.18    0.000    0.515    1.476    2.397    3.280    4.971    6.555    8.061    9.486   12.225   14.852
   82.02    0.000    0.251    1.124    1.959    2.770    4.334    5.843    7.255    8.642   11.252   13.708
   91.86    0.000    0.000    0.787    1.555    2.301    3.750    5.146    6.504    7.818   10.317   12.702
   98.43    0.000    0.000    0.566    1.291    2.001    3.380    4.717    6.010    7.277    9.705   12.027
  114.83    0.000    0.000    0.000    0.658    1.288    2.514    3.705    4.873    6.021    8.245   10.415
  131.23    0.000    0.000    0.000    0.008    0.588    1.698    2.776    3.833    4.869    6.902    8.896
  147.64    0.000    0.000    0.000    0.000    0.000    0.898    1.887    2.844    3.802    5.667    7.491
  164.04    0.000    0.000    0.000    0.000    0.000    0.079    1.004    1.902    2.775    4.498    6.186
            </tableData>
          </table>
        </function>
        <output>external_reactions/propeller/magnitude</output>
      </fcs_function>
    </channel>
  </flight_control>

  <aerodynamics>
    <!-- the range JSBSim's trim searches for alpha: below the book's stall (CL peaks at 24 deg) -->
    <alphalimits unit="DEG">
      <min> -10 </min>
      <max> 22 </max>
    </alphalimits>
    <axis name="DRAG">
      <function name="aero/coefficient/CD_alpha">
        <description>Drag: CD_p + (CL0 + CL_alpha alpha)^2 / (pi e AR), CD_p 0.0437, e 0.9</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <table>
            <independentVar>aero/alpha-rad</independentVar>
            <tableData>
              -1.57080   0.65646
              -1.39626   0.52129
              -1.22173   0.40293
              -1.04720   0.30140
              -0.87266   0.21670
              -0.69813   0.14881
              -0.52360   0.09776
              -0.50615   0.09357
              -0.48869   0.08956
              -0.47124   0.08572
              -0.45379   0.08204
              -0.43633   0.07853
              -0.41888   0.07520
              -0.40143   0.07202
              -0.38397   0.06902
              -0.36652   0.06619
              -0.34907   0.06352
              -0.33161   0.06102
              -0.31416   0.05869
              -0.29671   0.05653
              -0.27925   0.05454
              -0.26180   0.05271
              -0.24435   0.05105
              -0.22689   0.04956
              -0.20944   0.04824
              -0.19199   0.04709
              -0.17453   0.04611
              -0.15708   0.04529
              -0.13963   0.04464
              -0.12217   0.04416
              -0.10472   0.04385
              -0.08727   0.04371
              -0.06981   0.04374
              -0.05236   0.04393
              -0.03491   0.04429
              -0.01745   0.04482
               0.00000   0.04552
               0.01745   0.04639
               0.03491   0.04742
               0.05236   0.04862
               0.06981   0.04999
               0.08727   0.05153
               0.10472   0.05324
               0.12217   0.05512
               0.13963   0.05716
               0.15708   0.05937
               0.17453   0.06175
               0.19199   0.06430
               0.20944   0.06702
               0.22689   0.06990
               0.24435   0.07296
               0.26180   0.07618
               0.27925   0.07957
               0.29671   0.08313
               0.31416   0.08685
               0.33161   0.09075
               0.34907   0.09481
               0.36652   0.09904
               0.38397   0.10344
               0.40143   0.10801
               0.41888   0.11275
               0.43633   0.11765
               0.45379   0.12272
               0.47124   0.12796
               0.48869   0.13337
               0.50615   0.13895
               0.52360   0.14469
               0.54105   0.15061
               0.55851   0.15669
               0.57596   0.16294
               0.59341   0.16936
               0.61087   0.17594
               0.62832   0.18270
               0.64577   0.18962
               0.66323   0.19671
               0.68068   0.20397
               0.69813   0.21140
               0.87266   0.29493
               1.04720   0.39528
               1.22173   0.51246
               1.39626   0.64646
               1.57080   0.79728
            </tableData>
          </table>
        </product>
      </function>
      <!-- CD_q = 0 and CD_de = 0 in the book -->
      <function name="aero/coefficient/CD_beta">
        <description>Drag of sideslip (not in the book: the side force's work, CY_beta beta^2)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>aero/beta-rad</property>
          <property>aero/beta-rad</property>
          <value>0.98</value>
        </product>
      </function>
    </axis>

    <axis name="SIDE">
      <function name="aero/coefficient/CY_beta">
        <description>Side force of sideslip, CY_beta -0.98</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>aero/beta-rad</property>
          <value>-0.98</value>
        </product>
      </function>
      <function name="aero/coefficient/CY_dr">
        <description>Side force of rudder, CY_dr -0.17</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>fcs/rudder-pos-rad</property>
          <value>-0.17</value>
        </product>
      </function>
    </axis>

    <axis name="LIFT">
      <function name="aero/coefficient/CL_alpha">
        <description>Lift: linear (CL0 0.28, CL_alpha 3.45) blended into flat-plate lift past the stall</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <table>
            <independentVar>aero/alpha-rad</independentVar>
            <tableData>
              -1.57080  -0.00000
              -1.39626  -0.33682
              -1.22173  -0.60402
              -1.04720  -0.75000
              -0.87266  -0.75441
              -0.69813  -0.63304
              -0.52360  -0.50722
              -0.50615  -0.56770
              -0.48869  -0.68844
              -0.47124  -0.85605
              -0.45379  -1.00813
              -0.43633  -1.09111
              -0.41888  -1.10636
              -0.40143  -1.08050
              -0.38397  -1.03482
              -0.36652  -0.98054
              -0.34907  -0.92271
              -0.33161  -0.86345
              -0.31416  -0.80361
              -0.29671  -0.74354
              -0.27925  -0.68339
              -0.26180  -0.62319
              -0.24435  -0.56299
              -0.22689  -0.50278
              -0.20944  -0.44257
              -0.19199  -0.38235
              -0.17453  -0.32214
              -0.15708  -0.26192
              -0.13963  -0.20171
              -0.12217  -0.14150
              -0.10472  -0.08128
              -0.08727  -0.02107
              -0.06981   0.03914
              -0.05236   0.09936
              -0.03491   0.15957
              -0.01745   0.21979
               0.00000   0.28000
               0.01745   0.34021
               0.03491   0.40043
               0.05236   0.46064
               0.06981   0.52086
               0.08727   0.58107
               0.10472   0.64128
               0.12217   0.70150
               0.13963   0.76171
               0.15708   0.82192
               0.17453   0.88214
               0.19199   0.94235
               0.20944   1.00256
               0.22689   1.06278
               0.24435   1.12298
               0.26180   1.18318
               0.27925   1.24335
               0.29671   1.30345
               0.31416   1.36339
               0.33161   1.42293
               0.34907   1.48147
               0.36652   1.53757
               0.38397   1.58776
               0.40143   1.62391
               0.41888   1.62822
               0.43633   1.56774
               0.45379   1.40287
               0.47124   1.13578
               0.48869   0.85325
               0.50615   0.65080
               0.52360   0.54522
               0.54105   0.50470
               0.55851   0.49801
               0.57596   0.50690
               0.59341   0.52248
               0.61087   0.54070
               0.62832   0.55975
               0.64577   0.57881
               0.66323   0.59751
               0.68068   0.61563
               0.69813   0.63305
               0.87266   0.75441
               1.04720   0.75000
               1.22173   0.60402
               1.39626   0.33682
               1.57080   0.00000
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/coefficient/CL_de">
        <description>Lift of elevator, CL_de -0.36</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>fcs/elevator-pos-rad</property>
          <value>-0.36</value>
        </product>
      </function>
    </axis>

    <axis name="ROLL">
      <function name="aero/coefficient/Cl_beta">
        <description>Roll of sideslip, Cl_beta -0.12</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/beta-rad</property>
          <value>-0.12</value>
        </product>
      </function>
      <function name="aero/coefficient/Cl_p">
        <description>Roll damping, Cl_p -0.26</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property>
          <property>velocities/p-aero-rad_sec</property>
          <value>-0.26</value>
        </product>
      </function>
      <function name="aero/coefficient/Cl_r">
        <description>Roll of yaw rate, Cl_r 0.14</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property>
          <property>velocities/r-aero-rad_sec</property>
          <value>0.14</value>
        </product>
      </function>
      <function name="aero/coefficient/Cl_da">
        <description>Roll of aileron, Cl_da 0.08</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>fcs/left-aileron-pos-rad</property>
          <value>0.08</value>
        </product>
      </function>
      <function name="aero/coefficient/Cl_dr">
        <description>Roll of rudder, Cl_dr 0.105</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>fcs/rudder-pos-rad</property>
          <value>0.105</value>
        </product>
      </function>
    </axis>

    <axis name="PITCH">
      <function name="aero/coefficient/Cm0">
        <description>Pitch at zero alpha, Cm0 -0.02338</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <value>-0.02338</value>
        </product>
      </function>
      <function name="aero/coefficient/Cm_alpha">
        <description>Pitch stiffness, Cm_alpha -0.38</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <property>aero/alpha-rad</property>
          <value>-0.38</value>
        </product>
      </function>
      <function name="aero/coefficient/Cm_q">
        <description>Pitch damping, Cm_q -3.6</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <property>aero/ci2vel</property>
          <property>velocities/q-aero-rad_sec</property>
          <value>-3.6</value>
        </product>
      </function>
      <function name="aero/coefficient/Cm_de">
        <description>Pitch of elevator, Cm_de -0.5</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/cbarw-ft</property>
          <property>fcs/elevator-pos-rad</property>
          <value>-0.5</value>
        </product>
      </function>
    </axis>

    <axis name="YAW">
      <function name="aero/coefficient/Cn_beta">
        <description>Yaw stiffness, Cn_beta 0.25</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/beta-rad</property>
          <value>0.25</value>
        </product>
      </function>
      <function name="aero/coefficient/Cn_p">
        <description>Yaw of roll rate, Cn_p 0.022</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property>
          <property>velocities/p-aero-rad_sec</property>
          <value>0.022</value>
        </product>
      </function>
      <function name="aero/coefficient/Cn_r">
        <description>Yaw damping, Cn_r -0.35</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property>
          <property>velocities/r-aero-rad_sec</property>
          <value>-0.35</value>
        </product>
      </function>
      <function name="aero/coefficient/Cn_da">
        <description>Yaw of aileron, Cn_da 0.06</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>fcs/left-aileron-pos-rad</property>
          <value>0.06</value>
        </product>
      </function>
      <function name="aero/coefficient/Cn_dr">
        <description>Yaw of rudder, Cn_dr -0.032</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>metrics/bw-ft</property>
          <property>fcs/rudder-pos-rad</property>
          <value>-0.032</value>
        </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
