<?xml version="1.0"?>
<!--
  The Aerosonde model's engine: a placeholder that gives JSBSim a throttle (fcs/throttle-cmd-norm,
  which JSBSim's trim adjusts) and no thrust of its own (1 uW through a direct thruster). The
  thrust is the aircraft file's external force "propeller", tabulated from an APC 18x8E propeller
  driven by a 2207 W motor (make_tables.py beside aerosonde.xml says how).
-->
<electric_engine name="aerosonde_motor">
  <power unit="WATTS"> 0.000001 </power>
</electric_engine>
