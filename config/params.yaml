# Parameters of the mati_monitor node (ros__parameters form):
#   ros2 run mati_monitor mati_monitor --ros-args --params-file config/params.yaml
#   mati_monitor --ros-args --params-file config/params.yaml   (console script)
# A relative path here (config, log_dir) is relative to the directory of this file, from
# whatever directory the node starts; a relative config that is not found there is looked
# up in the package share (ament_index), where the shipped loop configs are installed.
mati_monitor:
  ros__parameters:
    config: loops_example2.yaml         # loop config file (required), next to this file
    status_topic: /mati_status          # DiagnosticArray verdicts (also sent to /diagnostics)
    status_period: 1.0                  # s between periodic status messages
    error_hold_s: 1.0                   # s that ERROR and WARN stay latched
    # log_dir: default $ROS_HOME/mati_monitor, else ~/.ros/mati_monitor (MCAP evidence files:
    # <log_dir>/<loop>/<UTC>_<loop>.mcap); set it here to override
    pre_trigger_s: 2.0                  # s of messages kept before a violation
    post_trigger_s: 2.0                 # s recorded after it
    record: events                      # events | all | off
    max_log_bytes: 1000000000           # disk budget of log_dir (oldest event files go first)
    split_bytes: 268435456              # record: all starts a new file after this many bytes
    use_certificate_cache: true         # reuse a saved certificate if the model digest matches
    foxglove_port: 0                    # Foxglove WebSocket server (0: off; pip extra foxglove)
    foxglove_host: 127.0.0.1            # address it binds (127.0.0.1: this machine only)
    use_sim_time: false                 # true to follow /clock (bags played with --clock)
