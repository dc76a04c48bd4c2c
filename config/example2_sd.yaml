# The paper's Example 2 (Heijmans et al. 2017) with both plant states sent in one message:
# sampled-data (one node, the whole error reset at each transmission). Issue 11: paper's
# method 1.38 s at delta = 0.1; constant-interval stability limit 1.8025 s.
name: example2_sd
plant:
  A: [[-0.8, 0.2], [-0.4, 0.6]]      # (1/5) [[-4, 1], [-2, 3]]
  B: [[-1.0], [2.0]]
  C: [[1, 0], [0, 1]]
controller:
  D: [[0.2, -0.5]]                   # u = -K y_hat with K = [-0.2, 0.5]
network:
  networked: outputs
  nodes: [[0, 1]]
  protocol: sampled-data
certify:
  delta: 0.1
