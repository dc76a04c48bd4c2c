# The paper's Example 2 (Heijmans et al. 2017): x_p' = A_P x_p + B_P u, u = -K x_hat,
# both plant states measured by their own network node, try-once-discard scheduling.
# mati certify reproduces Table 1 of Hertneck & Allgower (IFAC 2021) from this file.
name: example2
plant:
  A: [[-0.8, 0.2], [-0.4, 0.6]]      # (1/5) [[-4, 1], [-2, 3]]
  B: [[-1.0], [2.0]]
  C: [[1, 0], [0, 1]]
controller:
  D: [[0.2, -0.5]]                   # u = -K y_hat with K = [-0.2, 0.5]
network:
  networked: outputs
  nodes: [[0], [1]]
  protocol: TOD
certify:
  delta: [2, 1, 0.5, 0.2, 0.1]
