# pyvisa-sim model of the generic scpi supply (docs/rig.md): only queries are answered.
# pyvisa-sim parses a number with a decimal point only, so the shutdown's bare "CURR 0"
# is taken as a dialogue and MEAS:CURR? keeps answering the last decimal setpoint.
spec: "1.1"
devices:
  scpi:
    eom:
      ASRL INSTR: {q: "\n", r: "\n"}
      TCPIP INSTR: {q: "\n", r: "\n"}
      TCPIP SOCKET: {q: "\n", r: "\n"}
      USB INSTR: {q: "\n", r: "\n"}
      GPIB INSTR: {q: "\n", r: "\n"}
    dialogues:
      - {q: "*IDN?", r: "mcr-opt,pyvisa-sim-supply,0,1.0"}
      - {q: "CURR 0"}
    properties:
      current:
        default: 0.0
        getter: {q: "MEAS:CURR?", r: "{:.4f}"}
        setter: {q: "CURR {:f}"}
        specs: {min: -100, max: 100, type: float}
      output:
        default: "OFF"
        getter: {q: "OUTP?", r: "{:s}"}
        setter: {q: "OUTP {:s}"}
        specs: {valid: ["ON", "OFF"], type: str}
