# pyvisa-sim model of a points-v1 shape tracker: it sees no robot inserted (OK 0), as
# the dry run's tracker; for one that sees a simulated robot use mcr-opt rig-sim --plant.
spec: "1.1"
devices:
  points-v1:
    eom:
      ASRL INSTR: {q: "\n", r: "\n"}
      TCPIP INSTR: {q: "\n", r: "\n"}
      TCPIP SOCKET: {q: "\n", r: "\n"}
      USB INSTR: {q: "\n", r: "\n"}
      GPIB INSTR: {q: "\n", r: "\n"}
    error: ERR unknown command
    dialogues:
      - {q: "POINTS?", r: "OK 0"}
