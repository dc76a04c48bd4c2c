# The paper's Example 1 (Karafyllis & Kravaris 2009, Nesic et al. 2009): the plant
# x_p' = d x_p^2 - x_p^3 + u with an unknown constant |d| <= 1, the controller u = -2 x_hat,
# one node, sampled data. With e = x_hat - x_p: f = -2x + d x^2 - x^3 - 2e and g = -f.
# mati certify reproduces Hertneck & Allgower (IFAC 2021), Section 3.2: tau < 0.7909
# (baseline k = 0: tau < 0.4762), with a quartic storage function V(x).
name: example1
polynomial:
  states: [x]
  errors: [e]
  parameters: {d: [-1, 1]}
  f: ['-2*x + d*x**2 - x**3 - 2*e']
  g: ['2*x - d*x**2 + x**3 + 2*e']
  y: [x]                       # the networked signal: g must be -(dy/dx) f (checked)
  V_degree: 4
network:
  nodes: 1
  protocol: sampled-data
certify:
  delta: 0.1
