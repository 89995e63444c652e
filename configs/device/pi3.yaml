# The robot's computer, a Raspberry Pi 3: a decision takes effect latency_factor x the policy's
# ms/frame measured at the end of training (one thread on this machine). 4.0 is the ratio of
# the paper's Table 3 (Pi 3 vs desktop). Used by the closed-loop score (docs/simulator.md).
name: pi3
latency_factor: 4.0     # latency = factor x measured ms/frame (null when latency_s is set)
latency_s: null         # a fixed latency in seconds instead (null when latency_factor is set)
frame_period_s: 0.0333333333333  # camera frame interval: the shortest time between decisions
