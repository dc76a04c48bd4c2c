# Loop config for `mati demo --protocol RR`: the paper's Example 2 under round-robin
# scheduling (config/loops_example2.yaml is the TOD one). The demo's network node publishes
# each transmission as the transmitting node's geometry_msgs/PointStamped on these topics.
loops:
  - name: example2
    model: example2_rr.yaml         # model file, relative to this file
    delta: 0.1                      # which delta's certificate to use
    mati: null                      # a number here skips certification (seconds)
    warn_ratio: 0.8                 # intervals >= 0.8 MATI are warnings
    channels:
      - {topic: /ncs/x1, type: geometry_msgs/msg/PointStamped, node: 0, stamp: header}
      - {topic: /ncs/x2, type: geometry_msgs/msg/PointStamped, node: 1, stamp: header}
