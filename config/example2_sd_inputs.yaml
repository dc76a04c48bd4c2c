# The paper's Example 2 (Heijmans et al. 2017) with the input networked instead: the
# controller reads both states directly, u = -K x_p is sent to the actuator (sampled-data,
# one node). Issue 11: paper's method 1.549 s at delta = 0.1; constant-interval stability
# limit 1.8025 s (the same sampled loop as example2_sd.yaml: with a static controller, holding
# y or holding u = -K y gives the same plant input).
name: example2_sd_inputs
plant:
  A: [[-0.8, 0.2], [-0.4, 0.6]]      # (1/5) [[-4, 1], [-2, 3]]
  B: [[-1.0], [2.0]]
  C: [[1, 0], [0, 1]]
controller:
  D: [[0.2, -0.5]]                   # u = -K y with K = [-0.2, 0.5]
network:
  networked: inputs
  nodes: [[0]]
  protocol: sampled-data
certify:
  delta: 0.1
