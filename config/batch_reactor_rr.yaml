# The batch reactor of Walsh, Ye & Bushnell, "Stability analysis of networked control systems",
# IEEE TCST 10(3), 2002 (linearised unstable batch reactor, PI controller), the standard NCS
# benchmark: both plant outputs are networked, each by its own node, round-robin scheduling.
# Data as in NOTES 1.7. Paper's method (delta = 0.1): RR 0.0077 / 0.0154 s (baseline/improved).
name: batch_reactor_rr
plant:
  A: [[1.38, -0.2077, 6.715, -5.676],
      [-0.5814, -4.29, 0, 0.675],
      [1.067, 4.273, -6.654, 5.893],
      [0.048, 4.273, 1.343, -2.104]]
  B: [[0, 0], [5.679, 0], [1.136, -3.146], [1.136, 0]]
  C: [[1, 0, 1, -1], [0, 1, 0, 0]]
controller:
  A: [[0, 0], [0, 0]]
  B: [[0, 1], [1, 0]]
  C: [[-2, 0], [0, 8]]
  D: [[0, -2], [5, 0]]
network:
  networked: outputs
  nodes: [[0], [1]]
  protocol: RR
certify:
  delta: 0.1
