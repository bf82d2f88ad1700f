# pyvisa-sim model of a Kepco BOP in remote SCPI (the kepco-bop driver, docs/rig.md).
# Static: the measured current is the last setpoint (no coil physics; mcr-opt rig-sim
# has that); SYST:ERR? is always clean. Resources come from a rig YAML (rig_*.yaml).
spec: "1.1"
devices:
  kepco-bop:
    eom:
      ASRL INSTR: {q: "\n", r: "\n"}
      TCPIP INSTR: {q: "\n", r: "\n"}
      TCPIP SOCKET: {q: "\n", r: "\n"}
      USB INSTR: {q: "\n", r: "\n"}
      GPIB INSTR: {q: "\n", r: "\n"}
    error: '-100,"Command error"'
    dialogues:
      - {q: "*IDN?", r: "KEPCO,BOP 20-20,pyvisa-sim,1.0"}
      - {q: "SYST:ERR?", r: '0,"No error"'}
      - {q: "FUNC:MODE CURR"}
    properties:
      current:
        default: 0.0
        getter: {q: "MEAS:CURR?", r: "{:.4f}"}
        setter: {q: "CURR {:f}"}
        specs: {min: -20, max: 20, type: float}
      compliance:
        default: 20.0
        getter: {q: "VOLT?", r: "{:.4f}"}
        setter: {q: "VOLT {:f}"}
        specs: {min: 0, max: 20, type: float}
      output:
        default: "OFF"
        getter: {q: "OUTP?", r: "{:s}"}
        setter: {q: "OUTP {:s}"}
        specs: {valid: ["ON", "OFF"], type: str}
