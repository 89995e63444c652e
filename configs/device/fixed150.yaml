# A device whose decisions take effect a fixed 150 ms after their frame, whatever the policy's
# measured speed (the paper's Pi 3 time of its middle model). device=fixed150.
name: fixed150
latency_factor: null    # latency = factor x measured ms/frame (null when latency_s is set)
latency_s: 0.15         # fixed latency in seconds
frame_period_s: 0.0333333333333  # camera frame interval: the shortest time between decisions
