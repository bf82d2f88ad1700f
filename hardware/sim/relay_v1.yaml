# pyvisa-sim model of a relay-v1 polarity relay (docs/rig.md).
spec: "1.1"
devices:
  relay-v1:
    eom:
      ASRL INSTR: {q: "\n", r: "\n"}
      TCPIP INSTR: {q: "\n", r: "\n"}
      TCPIP SOCKET: {q: "\n", r: "\n"}
      USB INSTR: {q: "\n", r: "\n"}
      GPIB INSTR: {q: "\n", r: "\n"}
    error: ERR
    properties:
      polarity:
        default: "+"
        getter: {q: "POL?", r: "{:s}"}
        setter: {q: "POL {:s}", r: OK, e: ERR}
        specs: {valid: ["+", "-"], type: str}
