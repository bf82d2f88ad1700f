# pyvisa-sim model of the uStepper S inserter (ustepper-gcode: G0 A<steps> answers OK; M0 stops).
spec: "1.1"
devices:
  ustepper-gcode:
    eom:
      ASRL INSTR: {q: "\n", r: "\n"}
      TCPIP INSTR: {q: "\n", r: "\n"}
      TCPIP SOCKET: {q: "\n", r: "\n"}
      USB INSTR: {q: "\n", r: "\n"}
      GPIB INSTR: {q: "\n", r: "\n"}
    error: ERR
    dialogues:
      - {q: "M0"}
    properties:
      move:
        default: 0
        getter: {q: "G0?", r: "{:d}"}
        setter: {q: "G0 A{:d}", r: OK, e: ERR}
        specs: {type: int}
