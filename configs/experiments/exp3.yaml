# Experiment 3 (paper: "Tactile-driven leader-follower task"): a person guides the grasped bar
# origin -> x -> origin -> y -> origin -> z -> origin (waypoints in mm, in the base frame).
description: "exp3: leader-follower along x, y and z"
path_mm: [[0, 0, 0], [100, 0, 0], [0, 0, 0], [0, 100, 0], [0, 0, 0], [0, 0, 100], [0, 0, 0]]
grasp_force_n: 6.0      # a firm constant grasp of the bar (not a cup: it cannot be crushed)
timeout_s: 90
trials: 1
seed: 200
baselines: true         # the same with a constant gain instead of k(F)
