# Experiment 2 (paper: "Moving robot with external disturbance"): fill the cup, rotate the hand
# gamma = 120 deg about the grasp frame and back while the rice pours out; 20 trials.
description: "exp2: fill, pour by rotating 120 deg about the grasp frame, and back"
mass_g: 200
gamma_deg: 120
rotation_speed_deg_s: 30
hold_s: 3.0
trials: 20
seed: 100
baselines: true         # the same without the gravity scaling
baseline_trials: 5
