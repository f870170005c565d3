<?xml version="1.0"?>
<!-- The swarm mesh's own MAVLink dialect: one message, on the mesh link only (companion to
     companion), apart from the autopilot links' ardupilotmega. bridge/swarm_mesh.py is generated
     from this file by pymavlink's own generator (pymavlink.tools.mavgen, language Python3, wire
     protocol 2.0, output bridge/swarm_mesh.py; tests/bridge/test_mesh_codec.py checks it is
     what the generator makes of this file).
     (controllers/dynamic_consensus.py says what the fields mean; bridge/mesh_codec.py why not
     DEBUG_FLOAT_ARRAY). -->
<mavlink>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
    <message id="42700" name="MESH_MOMENTS">
      <description>One node's dynamic average consensus state in one exchange of the swarm mesh. The sender is the frame's system id.</description>
      <field type="uint32_t" name="exchange">Exchange number k (slot k of the mesh clock).</field>
      <field type="uint32_t[3]" name="heard">Bit j of heard[q] set: node j's message of exchange k-1-q arrived.</field>
      <field type="int16_t[3]" name="ref_cell">Reference point of the moments, in grid cells (north, east, down).</field>
      <field type="float[29]" name="moments">The consensus state: the 29 moments about the reference point, SI units.</field>
    </message>
  </messages>
</mavlink>
