# pyvisa-sim model of a Lake Shore F71 teslameter (the lakeshore-f71 driver). Static:
# it reads zero field, so a rig file rehearsed with it fails the cross-check as soon as
# a current flows; use mcr-opt rig-sim --teslameter for a teslameter that sees the coils.
spec: "1.1"
devices:
  lakeshore-f71:
    eom:
      ASRL INSTR: {q: "\n", r: "\n"}
      TCPIP INSTR: {q: "\n", r: "\n"}
      TCPIP SOCKET: {q: "\n", r: "\n"}
      USB INSTR: {q: "\n", r: "\n"}
      GPIB INSTR: {q: "\n", r: "\n"}
    dialogues:
      - {q: "*IDN?", r: "LSCI,F71,pyvisa-sim,1.0"}
      - {q: "UNIT:FIEL TESL"}
      - {q: "FETC:DC? ALL", r: "0.0000000e+00,0.0000000e+00,0.0000000e+00"}
