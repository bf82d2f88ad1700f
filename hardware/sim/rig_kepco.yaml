# The resources of hardware/example_rig_kepco.toml, simulated: that rig file sets
# [visa] backend = "sim/rig_kepco.yaml@sim" (docs/rig.md, "VISA resources"). pyvisa-sim
# names serial ports by number (ASRL1::INSTR); on the real rig write the device path
# (ASRL/dev/ttyUSB0::INSTR) and backend = "@py".
spec: "1.1"
resources:
  ASRL1::INSTR: {device: kepco-bop, filename: kepco_bop.yaml}
  ASRL2::INSTR: {device: kepco-bop, filename: kepco_bop.yaml}
  TCPIP::192.168.1.20::5025::SOCKET: {device: kepco-bop, filename: kepco_bop.yaml}
  ASRL4::INSTR: {device: ustepper-gcode, filename: ustepper_gcode.yaml}
  ASRL8::INSTR: {device: points-v1, filename: points_v1.yaml}
  GPIB0::12::INSTR: {device: lakeshore-f71, filename: lakeshore_f71.yaml}
  ASRL9::INSTR: {device: scpi, filename: scpi_supply.yaml}
