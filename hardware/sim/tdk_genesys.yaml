# pyvisa-sim model of one TDK-Lambda Genesys unit in its GEN language (the tdk-genesys
# driver, docs/rig.md); lines end with "\r". Static: MC? answers the last PC. One unit a
# resource, at addresses 1 (x), 2 (y), 3 (z) and 6; a real multi-drop line is one
# resource with several addresses, which pyvisa-sim cannot keep apart.
spec: "1.1"
devices:
  tdk-genesys:
    eom:
      ASRL INSTR: {q: "\r", r: "\r"}
      TCPIP INSTR: {q: "\r", r: "\r"}
      TCPIP SOCKET: {q: "\r", r: "\r"}
      USB INSTR: {q: "\r", r: "\r"}
      GPIB INSTR: {q: "\r", r: "\r"}
    error: C01
    dialogues:
      - {q: "ADR 1", r: OK}
      - {q: "ADR 2", r: OK}
      - {q: "ADR 3", r: OK}
      - {q: "ADR 6", r: OK}
      - {q: "FLD 0", r: OK}
      - {q: "STT?", r: "MV(0.000),PV(20.000),MC(0.000),PC(0.000),SR(00),FR(00)"}
    properties:
      current:
        default: 0.0
        getter: {q: "MC?", r: "{:.3f}"}
        setter: {q: "PC {:f}", r: OK, e: E04}
        specs: {min: 0, max: 20, type: float}
      voltage:
        default: 0.0
        getter: {q: "PV?", r: "{:.3f}"}
        setter: {q: "PV {:f}", r: OK, e: E04}
        specs: {min: 0, max: 30, type: float}
      ovp:
        default: 33.0
        getter: {q: "OVP?", r: "{:.2f}"}
        setter: {q: "OVP {:f}", r: OK, e: E04}
        specs: {min: 0, max: 33, type: float}
      output:
        default: 0
        getter: {q: "OUT?", r: "{:d}"}
        setter: {q: "OUT {:d}", r: OK, e: E04}
        specs: {valid: [0, 1], type: int}
