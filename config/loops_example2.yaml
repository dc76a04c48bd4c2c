# Loop config for the mati_monitor node and `mati replay`: the paper's Example 2 with TOD.
# Each plant state is its own network node; the demo's network node publishes each
# transmission as a geometry_msgs/msg/PointStamped (header.stamp = transmission time) on
# these topics.
loops:
  - name: example2
    model: example2_tod.yaml        # model file, relative to this file
    delta: 0.1                      # which delta's certificate to use (default: the first)
    mati: null                      # a number here skips certification (seconds)
    warn_ratio: 0.8                 # intervals >= 0.8 MATI are warnings
    channels:
      - {topic: /ncs/x1, type: geometry_msgs/msg/PointStamped, node: 0, stamp: header}
      - {topic: /ncs/x2, type: geometry_msgs/msg/PointStamped, node: 1, stamp: header}
