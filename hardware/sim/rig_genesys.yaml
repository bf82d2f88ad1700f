# The resources of hardware/example_rig_genesys.toml, simulated (see rig_kepco.yaml).
spec: "1.1"
resources:
  ASRL1::INSTR: {device: tdk-genesys, filename: tdk_genesys.yaml}
  ASRL2::INSTR: {device: tdk-genesys, filename: tdk_genesys.yaml}
  ASRL3::INSTR: {device: tdk-genesys, filename: tdk_genesys.yaml}
  ASRL4::INSTR: {device: ustepper-gcode, filename: ustepper_gcode.yaml}
  ASRL8::INSTR: {device: points-v1, filename: points_v1.yaml}
  ASRL5::INSTR: {device: relay-v1, filename: relay_v1.yaml}
  ASRL6::INSTR: {device: relay-v1, filename: relay_v1.yaml}
  ASRL7::INSTR: {device: relay-v1, filename: relay_v1.yaml}
  USB0::0x1FB9::0x0405::F71-0001::INSTR: {device: lakeshore-f71, filename: lakeshore_f71.yaml}
  GPIB0::12::INSTR: {device: lakeshore-475, filename: lakeshore_475.yaml}
