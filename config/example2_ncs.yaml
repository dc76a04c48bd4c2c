# The paper's Example 2 given directly as the NCS of eq. eq_sys_lin:
# A = A_P - B_P K, E = -B_P K, C = -A, F = -E (same loop as example2_tod.yaml).
name: example2_ncs
ncs:
  A: [[-1.0, 0.7], [0.0, -0.4]]
  E: [[-0.2, 0.5], [0.4, -1.0]]
  C: [[1.0, -0.7], [0.0, 0.4]]
  F: [[0.2, -0.5], [-0.4, 1.0]]
network:
  nodes: 2
  protocol: TOD
certify:
  delta: [2, 1, 0.5, 0.2, 0.1]
