# Experiment 3 (paper: "Tactile-driven leader-follower task"): a person guides the grasped bar
# origin -> x -> origin -> y -> origin -> z -> origin (waypoints in mm, in the base frame).
description: "exp3: leader-follower along x, y and z"
path_mm: [[0, 0, 0], [100, 0, 0], [0, 0, 0], [0, 100, 0], [0, 0, 0], [0, 0, 100], [0, 0, 0]]
grasp_force_n: 6.0      # a firm constant grasp of the bar (not a cup: it cannot be crushed)
# the follower's baseline is taken once the grip has settled (summed normal force changing by under
# 0.05 N/s over 1 s): the hand's servo winds back the droop of a new grip for seconds, and a baseline
# taken before that reads the rest of the tightening (about 0.3 N) as a push, a creep of 2-3 mm/s
settle_rate_n_per_s: 0.05
settle_window_s: 1.0
settle_timeout_s: 8.0
timeout_s: 90
# the leader's release is sensed: once the leader has pushed, every grasp-frame force (relative to
# the follower's baseline) under the follower's 0.2 N dead-band for 3 s; rests at the waypoints must
# be shorter than that
release_threshold_n: 0.2
release_quiet_s: 3.0
trials: 1
seed: 200
baselines: true         # the same with a constant gain instead of k(F)
