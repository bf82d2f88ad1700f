# pyvisa-sim model of a Lake Shore 475 gaussmeter (the lakeshore-475 driver). Static:
# it reads zero field (see lakeshore_f71.yaml).
spec: "1.1"
devices:
  lakeshore-475:
    eom:
      ASRL INSTR: {q: "\n", r: "\n"}
      TCPIP INSTR: {q: "\n", r: "\n"}
      TCPIP SOCKET: {q: "\n", r: "\n"}
      USB INSTR: {q: "\n", r: "\n"}
      GPIB INSTR: {q: "\n", r: "\n"}
    dialogues:
      - {q: "*IDN?", r: "LSCI,MODEL475,pyvisa-sim,1.0"}
      - {q: "UNIT 2"}
      - {q: "RDGFIELD?", r: "+0.00000E+00"}
